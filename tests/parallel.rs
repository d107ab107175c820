//! Results do not depend on the rank count, the XDMF/HDF5 output written on
//! 2 ranks reads back, and a Gmsh-read mesh gives the same answer as the
//! generated mesh of the same geometry.

mod common;
use biofilm::io::hdf5::H5File;
use common::*;

#[test]
fn one_and_two_ranks_agree_2d() {
    let (a, b) = (out_dir("ranks-2d-1"), out_dir("ranks-2d-2"));
    let s1 = run_case(&case("mms-diffusion-2d.toml"), 1, &a, &["mesh.refine=2"]);
    let s2 = run_case(&case("mms-diffusion-2d.toml"), 2, &b, &["mesh.refine=2"]);
    assert_eq!(num(&s2, "ranks"), 2.0);
    let (u1, u2) = (read_field(&a, "u"), read_field(&b, "u"));
    assert_eq!(u1.coords, u2.coords, "the same nodes in the same original order");
    let d = rel_diff(&u1.values, &u2.values);
    eprintln!("2D: 1 vs 2 ranks max relative difference {d:.3e}");
    assert!(d < 1e-10, "fields differ by {d}");
    assert!((num(&s1, "l2_error") / num(&s2, "l2_error") - 1.0).abs() < 1e-8);
}

#[test]
fn one_and_two_ranks_agree_3d() {
    let (a, b) = (out_dir("ranks-3d-1"), out_dir("ranks-3d-2"));
    run_case(&case("mms-diffusion-3d.toml"), 1, &a, &["mesh.refine=1"]);
    run_case(&case("mms-diffusion-3d.toml"), 2, &b, &["mesh.refine=1"]);
    let d = rel_diff(&read_field(&a, "u").values, &read_field(&b, "u").values);
    eprintln!("3D: 1 vs 2 ranks max relative difference {d:.3e}");
    assert!(d < 1e-10, "fields differ by {d}");
}

#[test]
fn output_written_on_two_ranks_reads_back() {
    let out = out_dir("readback-2");
    let s = run_case(&case("heat-transient-2d.toml"), 2, &out, &[]);
    let f = H5File::open(&out.join("fields.h5")).unwrap();
    let (tdims, topo) = f.read_i64("/mesh/topology").unwrap();
    let (gdims, geo) = f.read_f64("/mesh/geometry/0").unwrap();
    assert_eq!(tdims, vec![num(&s, "cells") as usize, 4]);
    assert_eq!(gdims, vec![num(&s, "nodes") as usize, 2]);
    let n = gdims[0] as i64;
    assert!(topo.iter().all(|&v| v >= 0 && v < n), "topology indexes existing nodes");
    // Outputs 0 (initial) .. 4 (t = 1, every 5th of 20 steps); the last matches the exact solution.
    let (vdims, u) = f.read_f64("/fields/u/4").unwrap();
    assert_eq!(vdims, vec![gdims[0], 1]);
    let t: f64 = 1.0;
    let mut max_err = 0.0f64;
    for i in 0..gdims[0] {
        let (x, y) = (geo[2 * i], geo[2 * i + 1]);
        let exact = (-t).exp() * (std::f64::consts::PI * x).sin() * (std::f64::consts::PI * y).sin() + x;
        max_err = max_err.max((u[i] - exact).abs());
    }
    eprintln!("readback: nodal max error at t=1: {max_err:.3e}");
    assert!(max_err < 5e-3, "values read back do not match the solution: {max_err}");
    assert!(max_err > 0.0);
    let xdmf = std::fs::read_to_string(out.join("fields.xdmf")).unwrap();
    assert_eq!(xdmf.matches("<Grid Name=\"step").count(), 5);
    assert!(xdmf.contains("fields.h5:/fields/u/4"));
    let csv = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 20);
    assert!(out.join("case.resolved.toml").exists());
}

#[test]
fn gmsh_and_generated_meshes_give_the_same_answer() {
    for (case_name, mesh_file, axes, cells) in [
        ("mms-diffusion-2d.toml", "meshes/unit-square.msh", vec!["x", "y"], 8),
        ("mms-diffusion-3d.toml", "meshes/unit-cube.msh", vec!["x", "y", "z"], 4),
    ] {
        let axis_sets: Vec<String> = axes
            .iter()
            .map(|a| format!("mesh.{a}={{points=[0.0,1.0],cells=[{cells}]}}"))
            .collect();
        let mut gen_sets: Vec<&str> = axis_sets.iter().map(String::as_str).collect();
        let a = out_dir(&format!("gen-{case_name}"));
        let sg = run_case(&case(case_name), 1, &a, &gen_sets);
        let file_set = format!("mesh.file=\"{mesh_file}\"");
        gen_sets.push("mesh.kind=\"gmsh\"");
        gen_sets.push(&file_set);
        let b = out_dir(&format!("msh-{case_name}"));
        let sm = run_case(&case(case_name), 2, &b, &gen_sets);
        assert_eq!(num(&sg, "cells"), num(&sm, "cells"));
        let (fg, fm) = (read_field(&a, "u"), read_field(&b, "u"));
        // Match nodes by coordinates.
        let key = |c: &[f64]| -> Vec<i64> { c.iter().map(|v| (v * 1e9).round() as i64).collect() };
        let mut by_pos = std::collections::HashMap::new();
        for i in 0..fg.values.len() {
            by_pos.insert(key(&fg.coords[i * fg.dim..(i + 1) * fg.dim]), fg.values[i]);
        }
        let mut max_d = 0.0f64;
        for i in 0..fm.values.len() {
            let v = by_pos[&key(&fm.coords[i * fm.dim..(i + 1) * fm.dim])];
            max_d = max_d.max((v - fm.values[i]).abs());
        }
        eprintln!("{case_name}: gmsh vs generated max difference {max_d:.3e}");
        assert!(
            max_d < 1e-10,
            "{case_name}: gmsh and generated meshes differ by {max_d}"
        );
        assert!((num(&sg, "l2_error") - num(&sm, "l2_error")).abs() < 1e-10);
    }
}

/// Rank 0 reads the mesh and sends each rank its part: after set-up no
/// rank holds more than its share of the mesh (1.3 × whole / ranks, the
/// part's own numbering and the partition's imbalance included) plus its
/// ghost nodes and halo cells.
#[test]
fn each_rank_holds_only_its_part_of_the_mesh() {
    let (_, s) = run_fresh("mesh-parts-2", "mms-diffusion-3d.toml", 2, &["mesh.refine=2"]);
    let m = &s["mesh_memory"];
    let whole = num(m, "whole_mesh_bytes");
    let parts = numbers(m, "part_bytes_by_rank");
    let halos = numbers(m, "halo_bytes_by_rank");
    assert_eq!(parts.len(), 2);
    assert!(whole > 1e5, "the whole mesh is {whole} B");
    for (r, (part, halo)) in parts.iter().zip(&halos).enumerate() {
        let share = (part - halo) / (whole / 2.0);
        eprintln!("rank {r}: part {part} B, halo {halo} B, {share:.3} × whole/2 without the halo");
        assert!(share <= 1.3, "rank {r} holds {share:.3} × its share of the mesh");
        assert!(*halo < 0.25 * part, "rank {r}: halo {halo} B of {part} B");
    }
}

/// The cells partitioned in parallel by PT-Scotch (on runs of the mesh,
/// each rank's part then built from the runs) give the answer of the
/// METIS path to the solver tolerance: steady FSI1 on a Gmsh mesh, 2 ranks.
#[test]
fn ptscotch_partition_gives_the_metis_answer() {
    let mesh = "mesh.file=\"meshes/turek-hron-fsi-H16.msh\"";
    let run = |name: &str, p: &str| {
        let sets = [mesh, p];
        run_fresh(name, "turek-hron-fsi1.toml", 2, &sets)
    };
    let (a, sa) = run("partition-metis", "mesh.partitioner=\"metis\"");
    let (b, sb) = run("partition-ptscotch", "mesh.partitioner=\"ptscotch\"");
    // Newton stops at 1e-8 of the first residual: the answers agree far closer.
    assert_same_values(
        &sa,
        &sb,
        &["drag", "lift", "ux_A", "uy_A"],
        1e-8,
        "PT-Scotch against METIS",
    );
    let d = rel_diff(&read_field(&a, "velocity").values, &read_field(&b, "velocity").values);
    eprintln!("PT-Scotch against METIS: velocity fields differ by {d:.2e}");
    assert!(d < 1e-8, "velocity differs by {d}");
    let parts = numbers(&sb["mesh_memory"], "part_bytes_by_rank");
    assert!(parts
        .iter()
        .all(|&p| p < 0.8 * num(&sb["mesh_memory"], "whole_mesh_bytes")));
    assert_ne!(
        numbers(&sa["mesh_memory"], "part_bytes_by_rank"),
        parts,
        "the two cut differently"
    );
}
