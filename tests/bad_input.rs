//! Broken input gives one line naming the file, the key or line and what
//! to change, a non-zero exit, no panic, and no results written.

mod common;
use common::*;
use std::path::{Path, PathBuf};

const GOOD: &str = r#"
[problem]
kind = "diffusion"

[mesh]
kind = "box"
x = { points = [0.0, 1.0], cells = [4] }
y = { points = [0.0, 1.0], cells = [4] }

[materials.domain]
diffusivity = 1.0

[[boundary]]
tags = ["left"]
type = "dirichlet"
value = "0"
"#;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Run `biofilm <cmd> case`, expect failure; return the single stderr line.
fn fails(cmd: &str, case_path: &Path, out: Option<&Path>) -> String {
    let mut c = biofilm(1);
    c.arg(cmd).arg(case_path);
    if let Some(o) = out {
        c.arg("-o").arg(o);
    }
    let o = c.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "expected failure for {}", case_path.display());
    assert_eq!(o.status.code(), Some(2), "input errors exit with 2: {err}");
    assert!(
        !err.contains("panicked") && !err.contains("backtrace") && !err.contains("RUST_BACKTRACE"),
        "{err}"
    );
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one line expected, got:\n{err}");
    lines[0].to_string()
}

fn check_fails(name: &str, text: &str, expect: &[&str]) {
    let dir = out_dir(&format!("bad-{name}"));
    let p = write(&dir, "case.toml", text);
    let line = fails("check", &p, None);
    for e in expect {
        assert!(line.contains(e), "`{line}` should mention `{e}`");
    }
    assert!(line.contains("case.toml"), "`{line}` should name the file");
    // The same case given to `run` writes nothing.
    let out = dir.join("results");
    fails("run", &p, Some(&out));
    assert!(!out.exists(), "no results for bad input");
}

#[test]
fn the_good_case_passes_check() {
    let dir = out_dir("bad-good");
    let p = write(&dir, "case.toml", GOOD);
    let o = biofilm(1).arg("check").arg(&p).output().unwrap();
    assert_success(&o, "check");
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("16 cells, 25 nodes") && s.contains("dofs      25"), "{s}");
}

#[test]
fn unknown_key() {
    check_fails(
        "unknown-key",
        &GOOD.replace("diffusivity = 1.0", "diffusivity = 1.0\ndifusivity = 2.0"),
        &["case.toml:12", "unknown field `difusivity`"],
    );
}

#[test]
fn wrong_type() {
    check_fails(
        "wrong-type",
        &GOOD.replace("diffusivity = 1.0", "diffusivity = \"fast\""),
        &["case.toml:11", "invalid type"],
    );
}

#[test]
fn negative_diffusivity() {
    check_fails(
        "negative",
        &GOOD.replace("diffusivity = 1.0", "diffusivity = -1e-9"),
        &["materials.domain.diffusivity", "positive"],
    );
}

#[test]
fn unknown_names_of_kinds_are_listed() {
    check_fails(
        "unknown-boundary-type",
        &GOOD.replacen("type = \"dirichlet\"", "type = \"dirichlett\"", 1),
        &[
            "boundary[].type",
            "`dirichlett`",
            "\"dirichlet\", \"neumann\", \"robin\" or \"slip\"",
        ],
    );
    check_fails(
        "unknown-problem-kind",
        &GOOD.replace("kind = \"diffusion\"", "kind = \"difusion\""),
        &["case.toml:", "problem.kind", "\"diffusion\""],
    );
}

#[test]
fn bad_expression() {
    check_fails(
        "expr",
        &GOOD.replace("value = \"0\"", "value = \"sin(x\""),
        &["boundary[0].value", "missing `)`"],
    );
}

#[test]
fn missing_mesh_file() {
    let text = GOOD.replace("kind = \"box\"", "kind = \"gmsh\"\nfile = \"nowhere.msh\"");
    check_fails("missing-msh", &text, &["mesh.file", "nowhere.msh", "does not exist"]);
}

#[test]
fn tags_that_the_mesh_does_not_have() {
    check_fails(
        "tag",
        &GOOD.replace("tags = [\"left\"]", "tags = [\"inlet\"]"),
        &["boundary[0].tags", "no boundary `inlet`", "left, right, bottom, top"],
    );
    check_fails(
        "region",
        &GOOD.replace("[materials.domain]", "[materials.biofilm]"),
        &["region `domain`", "[materials.domain]"],
    );
}

fn gmsh_case(dir: &Path) -> PathBuf {
    let text = GOOD.replace("kind = \"box\"", "kind = \"gmsh\"\nfile = \"mesh.msh\"");
    write(dir, "case.toml", &text)
}

#[test]
fn truncated_msh() {
    let dir = out_dir("bad-cut");
    let full = std::fs::read_to_string(root().join("cases/meshes/unit-square.msh")).unwrap();
    let cut = &full[..full.len() * 2 / 3];
    write(&dir, "mesh.msh", cut);
    let line = fails("check", &gmsh_case(&dir), None);
    let msg = line.split("mesh.msh:").nth(1).expect("names the mesh file and line");
    assert!(msg.contains("truncated"), "{line}");
}

#[test]
fn unreadable_msh() {
    let dir = out_dir("bad-unreadable");
    std::fs::write(dir.join("mesh.msh"), [0u8, 159, 146, 150, 255, 1, 2]).unwrap();
    let line = fails("check", &gmsh_case(&dir), None);
    assert!(line.contains("mesh.msh") && line.contains("ASCII MSH 4.1"), "{line}");
    write(&dir, "mesh.msh", "this is not a mesh\n");
    let line = fails("check", &gmsh_case(&dir), None);
    assert!(
        line.contains("mesh.msh") && line.contains("not a Gmsh MSH file"),
        "{line}"
    );
}

#[test]
fn bad_override_and_missing_case() {
    let dir = out_dir("bad-override");
    let p = write(&dir, "case.toml", GOOD);
    let o = biofilm(1)
        .args(["check"])
        .arg(&p)
        .args(["--set", "time.theta=0.2"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("time.theta") && err.contains("[0.5, 1]"), "{err}");
    let line = fails("check", &dir.join("absent.toml"), None);
    assert!(line.contains("absent.toml") && line.contains("cannot read"), "{line}");
}

#[test]
fn kept_jacobian_settings_outside_their_range() {
    for (set, key, hint) in [
        (
            "fsi.jacobian_reuse_contraction=1.5",
            "fsi.jacobian_reuse_contraction",
            "[0, 1)",
        ),
        ("fsi.anderson_depth=50", "fsi.anderson_depth", "at most 20"),
    ] {
        let o = biofilm(1)
            .args(["check"])
            .arg(case("turek-hron-fsi2.toml"))
            .args(["--set", set])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains(key) && err.contains(hint) && err.contains("turek-hron-fsi2.toml"),
            "{err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    }
}

#[test]
fn checkpoint_settings_that_cannot_work() {
    check_fails(
        "keep-no-checkpoint",
        &GOOD.replace("[problem]", "[output]\nkeep_checkpoints = 0\n\n[problem]"),
        &["output.keep_checkpoints", "at least the newest"],
    );
    check_fails(
        "periodic-checkpoints-of-growth",
        &growth().replace("[problem]", "[output]\ncheckpoint_every = 10\n\n[problem]"),
        &["output.checkpoint_every", "growth.keep_checkpoints"],
    );
}

#[test]
fn version_names_petsc_and_mpi() {
    let o = biofilm(1).arg("--version").output().unwrap();
    assert_success(&o, "--version");
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("biofilm 0.") && s.contains("PETSc") && s.contains("3.18") && s.contains("Open MPI"),
        "{s}"
    );
}

/// The good case as a fluid: the same mesh and condition, with a density,
/// a viscosity and a velocity on the left.
fn fluid() -> String {
    GOOD.replace("kind = \"diffusion\"", "kind = \"fluid\"")
        .replace("diffusivity = 1.0", "density = 1.0\nviscosity = 1e-3")
        .replace("value = \"0\"", "values = [\"1\", \"0\"]")
}

#[test]
fn fluid_without_viscosity() {
    check_fails(
        "fluid-viscosity",
        &fluid().replace("viscosity = 1e-3", ""),
        &["materials.domain.viscosity", "viscosity > 0"],
    );
}

#[test]
fn fluid_velocity_with_wrong_component_count() {
    check_fails(
        "fluid-components",
        &fluid().replace(r#"values = ["1", "0"]"#, r#"values = ["1", "0", "0"]"#),
        &["boundary[0].values", "2D"],
    );
}

#[test]
fn fluid_condition_that_does_not_exist() {
    check_fails(
        "fluid-robin",
        &fluid().replace(r#"type = "dirichlet""#, r#"type = "robin""#),
        &["boundary[0].type", "slip"],
    );
}

/// The good case's square split at y = 0.5, the lower half a biofilm
/// region, with `GROWTH_MODEL`.
fn growth() -> String {
    let (square, _) = GOOD.split_once("[materials.domain]").unwrap();
    let square = square.replace("kind = \"diffusion\"", "kind = \"growth\"").replace(
        "y = { points = [0.0, 1.0], cells = [4] }",
        "y = { points = [0.0, 0.5, 1.0], cells = [2, 2] }\n\
         region = [{ name = \"biofilm\", min = [0.0, 0.0], max = [1.0, 0.5] }]",
    );
    square + GROWTH_MODEL
}

/// Monod uptake in the biofilm, the concentration fixed on top, one growth step.
const GROWTH_MODEL: &str = r#"[materials.domain]
diffusivity = 1.0

[materials.biofilm]
diffusivity = 1.0
form = "conservative"
kinetics = "monod"
rate = 1.0
half_saturation = 0.1

[[boundary]]
field = "concentration"
tags = ["top"]
type = "dirichlet"
value = "1"

[time]
steady = false
dt = 0.1
t_end = 1.0

[growth]
flow = "none"
steps = 1
dt_bio = 1.0
k1 = 1e-3
inner_steps_first = 2
inner_steps = 1
fixed = ["top"]
"#;

/// Mistakes in the growth case: the output directory's name, the text
/// replaced, its replacement, and what the error line must mention.
#[rustfmt::skip]
const GROWTH_MISTAKES: [(&str, &str, &str, &[&str]); 19] = [
    ("growth-boundary-field", "field = \"concentration\"\n", "", &["boundary[0].field", "flow", "concentration"]),
    ("growth-fixed-tag", "fixed = [\"top\"]", "fixed = [\"lid\"]", &["growth.fixed", "lid"]),
    ("growth-no-biofilm", "form = \"conservative\"\n", "", &["materials", "conservative"]),
    ("growth-stress-measure", "k1 = 1e-3\n", "k1 = 1e-3\nstress_measure = \"force\"\n", &["growth.stress_measure", "force", "nodal-force"]),
    ("growth-reference-name", "k1 = 1e-3\n", "k1 = 1e-3\nreference_pressure = \"inlet\"\n", &["growth.reference_pressure", "inlet", "interface-mean"]),
    ("growth-reference-no-flow", "k1 = 1e-3\n", "k1 = 1e-3\nreference_pressure = 1.0\n", &["growth.reference_pressure", "no pressure"]),
    ("growth-depth", "k1 = 1e-3\n", "k1 = 1e-3\ndepth = 0.0\n", &["growth.depth", "> 0"]),
    ("growth-mean-skip", "k1 = 1e-3\n", "k1 = 1e-3\nmean_skip = 1\n", &["growth.mean_skip", "mean"]),
    ("growth-period-skip", "k1 = 1e-3\n", "k1 = 1e-3\nperiod_skip = 1\n", &["growth.period_skip", "periods"]),
    ("growth-period-tolerance", "k1 = 1e-3\n", "k1 = 1e-3\nperiod_tolerance = 0.1\n", &["growth.period_tolerance", "periods"]),
    ("remesh-when", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[remesh]\nmax_size = 0.1\n", &["remesh", "remesh.every", "remesh.min_quality"]),
    ("remesh-quality", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[remesh]\nmin_quality = 1.5\n", &["remesh.min_quality", "[0, 1)"]),
    ("remesh-size", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[remesh]\nevery = 1\nmax_size = -1.0\n", &["remesh.max_size", "> 0"]),
    ("detach-how", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[detachment]\nsubstratum = [\"bottom\"]\n", &["detachment", "erosion_speed", "attachment_strength"]),
    ("detach-speed", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[detachment]\nerosion_speed = 1e-9\n", &["detachment.erosion_speed", "shear_strength"]),
    ("detach-strength", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[detachment]\nattachment_strength = -1.0\n", &["detachment.attachment_strength", "> 0"]),
    ("detach-no-flow", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[detachment]\nattachment_strength = 1.0\nsubstratum = [\"bottom\"]\n", &["detachment.attachment_strength", "fsi"]),
    ("detach-grow-tag", "fixed = [\"top\"]\n", "fixed = [\"top\"]\ngrow_tag = \"interface\"\n\n[detachment]\nattachment_strength = 1.0\nsubstratum = [\"bottom\"]\n", &["detachment.attachment_strength", "grow_tag"]),
    ("remesh-key", "fixed = [\"top\"]\n", "fixed = [\"top\"]\n\n[remesh]\nevery = 1\nsize = 0.1\n", &["size", "max_size"]),
];

#[test]
fn growth_case_passes_check_and_its_mistakes_are_named() {
    let dir = out_dir("bad-growth-good");
    let p = write(&dir, "case.toml", &growth());
    let o = biofilm(1).arg("check").arg(&p).output().unwrap();
    assert_success(&o, "check of a growth case");
    for (name, from, to, expect) in GROWTH_MISTAKES {
        check_fails(name, &growth().replace(from, to), expect);
    }
    check_fails(
        "growth-section-elsewhere",
        &GOOD.replace(
            "[[boundary]]",
            "[growth]\nsteps = 1\ndt_bio = 1.0\ninner_steps_first = 1\ninner_steps = 1\n\n[[boundary]]",
        ),
        &["growth", "kind"],
    );
    // Remeshing: growth cases only, 2D only.
    check_fails(
        "remesh-elsewhere",
        &format!("{GOOD}\n[remesh]\nevery = 1\n"),
        &["remesh", "growth"],
    );
    let three_d = growth()
        .replace(
            "y = { points = [0.0, 0.5, 1.0], cells = [2, 2] }",
            "y = { points = [0.0, 0.5, 1.0], cells = [2, 2] }\nz = { points = [0.0, 1.0], cells = [1] }",
        )
        .replace("max = [1.0, 0.5] }", "max = [1.0, 0.5, 1.0] }")
        .replace("min = [0.0, 0.0], max", "min = [0.0, 0.0, 0.0], max");
    check_fails(
        "remesh-3d",
        &format!("{three_d}\n[remesh]\nevery = 1\n"),
        &["remesh", "2D"],
    );
}

#[test]
fn restart_of_a_case_that_does_not_grow() {
    let dir = out_dir("bad-restart-kind");
    let p = write(&dir, "case.toml", GOOD);
    let o = biofilm(1)
        .arg("run")
        .arg(&p)
        .arg("-o")
        .arg(dir.join("results"))
        .arg("--restart")
        .arg(dir.join("nothing.h5"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--restart") && err.contains("growth"), "{err}");
    assert!(!dir.join("results").join("summary.json").exists());
}

/// `biofilm check` on 2 ranks reading the mesh in runs (PT-Scotch): exit
/// 2, one error line (mpirun's own report aside) naming the mesh file.
fn fails_in_runs(dir: &Path) -> String {
    let text = GOOD.replace(
        "kind = \"box\"",
        "kind = \"gmsh\"\nfile = \"mesh.msh\"\npartitioner = \"ptscotch\"",
    );
    let case_path = write(dir, "case.toml", &text);
    let o = biofilm(2).arg("check").arg(&case_path).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "input errors exit with 2: {err}");
    assert!(!err.contains("panicked") && !err.contains("backtrace"), "{err}");
    let ours: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(ours.len(), 1, "one error line expected, got:\n{err}");
    assert!(ours[0].contains("mesh.msh"), "names the mesh file: {}", ours[0]);
    ours[0].to_string()
}

#[test]
fn damaged_msh_read_in_runs_on_two_ranks() {
    let dir = out_dir("bad-runs");
    let full = std::fs::read_to_string(root().join("cases/meshes/unit-square.msh")).unwrap();
    write(&dir, "mesh.msh", &full[..full.len() * 2 / 3]);
    assert!(fails_in_runs(&dir).contains("truncated"));
    std::fs::write(dir.join("mesh.msh"), [0u8, 159, 146, 150, 255, 1, 2]).unwrap();
    assert!(fails_in_runs(&dir).contains("ASCII MSH 4.1"));
    write(&dir, "mesh.msh", "this is not a mesh\n");
    assert!(fails_in_runs(&dir).contains("not a Gmsh MSH file"));
    // An element naming a node that does not exist.
    write(&dir, "mesh.msh", &full.replacen("\n2 5 6 \n", "\n2 5 999 \n", 1));
    assert!(fails_in_runs(&dir).contains("not in $Nodes"));
    // A node tag given twice.
    write(&dir, "mesh.msh", &full.replacen("\n2\n1 0 0\n", "\n1\n1 0 0\n", 1));
    assert!(fails_in_runs(&dir).contains("appears twice"));
    // A boundary line that is no cell's face.
    write(&dir, "mesh.msh", &full.replacen("\n1 1 5 \n", "\n1 1 7 \n", 1));
    assert!(fails_in_runs(&dir).contains("not a face of any cell"));
    // Two $Nodes sections: refused by both readers.
    let nodes = &full[full.find("$Nodes").unwrap()..full.find("$EndNodes").unwrap() + "$EndNodes\n".len()];
    let twice = full.replacen(nodes, &format!("{nodes}{nodes}"), 1);
    write(&dir, "mesh.msh", &twice);
    assert!(fails_in_runs(&dir).contains("second $Nodes"));
    assert!(fails("check", &gmsh_case(&dir), None).contains("second $Nodes"));
    // The good file passes.
    write(&dir, "mesh.msh", &full);
    let text = GOOD.replace(
        "kind = \"box\"",
        "kind = \"gmsh\"\nfile = \"mesh.msh\"\npartitioner = \"ptscotch\"",
    );
    let o = biofilm(2)
        .arg("check")
        .arg(write(&dir, "case.toml", &text))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The FSI Jacobian's matrix options: a value the solver cannot use is
/// named, with where to fix it, and the run writes nothing.
#[test]
fn fsi_matrix_options_with_values_the_solver_cannot_use() {
    for (options, hint) in [
        ("-fsi_mat_type foo", "`aij` or `nest`"),
        ("-fsi_mat_nest_hypre maybe", "true or false"),
    ] {
        let out = out_dir("bad-fsi-mat-options");
        std::fs::remove_dir_all(&out).ok();
        let o = biofilm(1)
            .args(["run", "-q"])
            .arg(case("fsi-tiny.toml"))
            .arg("-o")
            .arg(&out)
            .args(["--set", "fsi.solver=\"fieldsplit\""])
            .args(["--set", &format!("solver.options=\"{options}\"")])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        let name = options.split(' ').next().unwrap();
        assert!(
            err.contains(name) && err.contains(hint) && err.contains("fsi-tiny.toml"),
            "{err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
        assert!(!out.exists(), "nothing written for {options}");
    }
}
