//! A 2D mesh meshed afresh with Gmsh: the outline of every region (the
//! domain boundary and the interfaces between regions) is written as a
//! `.geo` script, the `gmsh` executable fills it, and the result is read
//! back with the region and boundary names, and ids, of the old mesh.
//!
//! Blossom recombination alone can leave a few triangles, so the outline
//! is given to Gmsh at twice its spacing (every other node of each curve
//! between junctions), Gmsh meshes and recombines that, and its
//! subdivision (`Mesh.SubdivisionAlgorithm = 1`) splits every cell into
//! quadrilaterals, which also halves the outline edges again. The midpoints
//! the subdivision puts on the outline are then moved onto the old outline
//! nodes they stand for: the new mesh has the old outline (nodes, tagged
//! faces, interface spacing; a curve between junctions with an odd number
//! of edges gets one node more, the midpoint of one of its edges); only
//! the interior changes. Gmsh gets
//! the outline on a grid of 1e-9 of the mesh's size (the points are moved
//! back afterwards too), because its meshes are not continuous in their
//! input: two meshes equal to round-off must give it the same script.

use super::{face_key, Mesh, QUAD_FACES};
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// How to remesh.
#[derive(Debug, Clone)]
pub struct RemeshOptions {
    /// Largest cell size inside the regions (the outline keeps its own
    /// spacing); `None`: sizes grow from the outline's.
    pub max_size: Option<f64>,
    /// The Gmsh executable.
    pub gmsh: PathBuf,
}

/// An edge of the outline: its end nodes, its face tag, and the regions
/// on its two sides (`u32::MAX` for none: the domain boundary), sorted.
#[derive(Debug, Clone)]
struct Edge {
    a: usize,
    b: usize,
    tag: Option<u32>,
    sides: [u32; 2],
}

/// Per region, its outline edges as walked with the region on the left:
/// (from, to, edge).
type Directed = BTreeMap<u32, Vec<(usize, usize, usize)>>;

/// One plane surface: a region's outer loop and its holes, as signed edge
/// indices (+1-based, negative when walked from b to a).
struct Surface {
    region: u32,
    loops: Vec<Vec<i64>>,
}

/// What Gmsh is asked for, and where the subdivision's outline midpoints go.
pub struct Plan {
    pub geo: String,
    /// (midpoint Gmsh makes, old outline node it stands for, length of
    /// the coarse edge).
    snaps: Vec<([f64; 2], [f64; 2], f64)>,
}

/// Remesh `mesh` (2D) in `work_dir` (which gets `remesh.geo` and
/// `remesh.msh`); the new mesh has the old region and boundary lists, so
/// ids stay valid.
pub fn remesh(mesh: &Mesh, opts: &RemeshOptions, work_dir: &Path) -> Result<Mesh, String> {
    let plan = plan(mesh, opts.max_size)?;
    let text = gmsh_text(&plan, opts, work_dir)?;
    read_back(
        &text,
        &work_dir.join("remesh.msh").display().to_string(),
        mesh,
        Some(&plan),
    )
}

/// The script for `mesh`'s outline (2D only).
pub fn plan(mesh: &Mesh, max_size: Option<f64>) -> Result<Plan, String> {
    if mesh.dim != 2 {
        return Err("remeshing is implemented for 2D meshes only".into());
    }
    let (fine, directed) = outline(mesh)?;
    let (coarse, mids, directed) = coarsen(mesh, &fine, &directed);
    let mut surfaces = Vec::new();
    for (r, list) in &directed {
        surfaces.extend(region_surfaces(mesh, *r, list, &coarse)?);
    }
    let grid = Grid::of(mesh);
    let xy = |n: usize| [mesh.node(n)[0], mesh.node(n)[1]];
    let mut snaps = Vec::new();
    let mut shortest: BTreeMap<usize, f64> = BTreeMap::new();
    for (e, m) in coarse.iter().zip(&mids) {
        let (a, b) = (grid.at(mesh.node(e.a)), grid.at(mesh.node(e.b)));
        let length = (a[0] - b[0]).hypot(a[1] - b[1]);
        if let Some(m) = m {
            snaps.push(([0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])], xy(*m), length));
        }
        for n in [e.a, e.b] {
            let l = shortest.entry(n).or_insert(length);
            *l = l.min(length);
        }
    }
    // The points themselves go back from the grid to where they were.
    snaps.extend(shortest.iter().map(|(&n, &l)| (grid.at(mesh.node(n)), xy(n), l)));
    Ok(Plan {
        geo: write_geo(mesh, &coarse, &surfaces, max_size, &grid),
        snaps,
    })
}

/// Coordinates as Gmsh gets them: on a grid of about 1e-9 of the mesh's extent,
/// so that meshes equal to round-off (a run on 1 and on 2 ranks) give Gmsh
/// the same input, and so the same mesh.
struct Grid {
    step: f64,
}

impl Grid {
    fn of(mesh: &Mesh) -> Grid {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for n in 0..mesh.n_nodes() {
            for k in 0..2 {
                lo[k] = lo[k].min(mesh.node(n)[k]);
                hi[k] = hi[k].max(mesh.node(n)[k]);
            }
        }
        // A power of two: the same for extents equal to round-off.
        let size = 1e-9 * (hi[0] - lo[0]).hypot(hi[1] - lo[1]);
        Grid {
            step: 2f64.powi(size.log2().floor() as i32),
        }
    }

    fn at(&self, p: &[f64]) -> [f64; 2] {
        // (+ 0.0: no negative zeros in the script.)
        [
            (p[0] / self.step).round() * self.step + 0.0,
            (p[1] / self.step).round() * self.step + 0.0,
        ]
    }
}

/// Gmsh's MSH 4.1 text for `plan`, made in `work_dir` (created if missing).
pub fn gmsh_text(plan: &Plan, opts: &RemeshOptions, work_dir: &Path) -> Result<String, String> {
    std::fs::create_dir_all(work_dir).map_err(|e| format!("creating {}: {e}", work_dir.display()))?;
    let (geo_path, msh_path) = (work_dir.join("remesh.geo"), work_dir.join("remesh.msh"));
    std::fs::write(&geo_path, &plan.geo).map_err(|e| format!("writing {}: {e}", geo_path.display()))?;
    let out = std::process::Command::new(&opts.gmsh)
        .arg("-2")
        .arg("-format")
        .arg("msh41")
        .arg("-o")
        .arg(&msh_path)
        .arg(&geo_path)
        .output()
        .map_err(|e| {
            format!(
                "cannot run `{}` ({e}); install Gmsh (scripts/install-deps) or set remesh.gmsh",
                opts.gmsh.display()
            )
        })?;
    let log = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() || !msh_path.exists() {
        let last = log.lines().rev().find(|l| l.contains("Error")).unwrap_or("no message");
        return Err(format!("gmsh failed on {}: {last}", geo_path.display()));
    }
    std::fs::read_to_string(&msh_path).map_err(|e| format!("reading {}: {e}", msh_path.display()))
}

/// The mesh of Gmsh's `text` (from `file`), with the region and boundary
/// names and ids of `old`, its outline midpoints moved as `plan` says
/// (none when the coordinates come from elsewhere, a checkpoint).
pub fn read_back(text: &str, file: &str, old: &Mesh, plan: Option<&Plan>) -> Result<Mesh, String> {
    let mut new = with_names_of(super::gmsh::parse(text, file).map_err(|e| e.0)?, old)?;
    if let Some(p) = plan {
        snap(&mut new, &p.snaps, file)?;
    }
    Ok(new)
}

/// Move the node at each snap's first point to its second.
fn snap(mesh: &mut Mesh, snaps: &[([f64; 2], [f64; 2], f64)], file: &str) -> Result<(), String> {
    let mut by_x: Vec<(f64, usize)> = (0..mesh.n_nodes()).map(|n| (mesh.node(n)[0], n)).collect();
    by_x.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (from, to, length) in snaps {
        // Gmsh writes 16 digits; its nodes are far closer than this.
        let tol = 1e-6 * length;
        let first = by_x.partition_point(|&(x, _)| x < from[0] - tol);
        let found = by_x[first..]
            .iter()
            .take_while(|&&(x, _)| x <= from[0] + tol)
            .map(|&(_, n)| n)
            .find(|&n| (mesh.node(n)[1] - from[1]).abs() <= tol);
        let Some(n) = found else {
            return Err(format!(
                "{file}: no node at the outline midpoint ({:.6e}, {:.6e}); gmsh did not subdivide the outline",
                from[0], from[1]
            ));
        };
        mesh.coords[2 * n..2 * n + 2].copy_from_slice(to);
    }
    match mesh.worst_cell() {
        Some((c, j)) if j <= 0.0 => Err(format!(
            "{file}: {} is inverted once the outline nodes are restored (corner Jacobian {j:.3e}); set remesh.max_size smaller",
            mesh.cell_name(c)
        )),
        _ => Ok(()),
    }
}

/// The outline edges of `mesh`: faces of one cell, or between cells of two
/// regions, each with the tag of the tagged face on it; and each region's
/// walk of them.
fn outline(mesh: &Mesh) -> Result<(Vec<Edge>, Directed), String> {
    let mut sides: HashMap<[usize; 4], Vec<(usize, usize, usize)>> = HashMap::new();
    for c in 0..mesh.n_cells() {
        let n = mesh.cell(c);
        for f in QUAD_FACES {
            sides
                .entry(face_key(&[n[f[0]], n[f[1]]]))
                .or_default()
                .push((c, n[f[0]], n[f[1]]));
        }
    }
    let tags: HashMap<[usize; 4], u32> = (0..mesh.n_faces())
        .map(|f| (face_key(mesh.face(f)), mesh.face_tag[f]))
        .collect();
    let region = |c: usize| mesh.cell_region[c];
    let mut edges = Vec::new();
    let mut directed = Directed::new();
    let mut keys: Vec<&[usize; 4]> = sides.keys().collect();
    keys.sort_unstable();
    for key in keys {
        let s = &sides[key];
        let on_outline = s.len() == 1 || region(s[0].0) != region(s[1].0);
        if !on_outline {
            if let Some(t) = tags.get(key) {
                return Err(format!(
                    "boundary `{}` has a face inside region `{}`; remeshing keeps tags on region outlines only",
                    mesh.boundaries[*t as usize],
                    mesh.regions[region(s[0].0) as usize]
                ));
            }
            continue;
        }
        let (_, a, b) = s[0];
        let mut two = [region(s[0].0), s.get(1).map_or(u32::MAX, |x| region(x.0))];
        two.sort_unstable();
        let e = edges.len();
        edges.push(Edge {
            a,
            b,
            tag: tags.get(key).copied(),
            sides: two,
        });
        for &(c, from, to) in s {
            directed.entry(region(c)).or_default().push((from, to, e));
        }
    }
    Ok((edges, directed))
}

/// The outline at twice its spacing: each curve between junctions (nodes
/// where the outline branches, its tag or sides change, or it turns by
/// more than 20°, so that no corner is cut) walked and its edges taken in
/// pairs. An odd curve ends with a single edge, which the subdivision
/// splits too: the new outline has one node more there, on the old edge.
/// A closed curve of fewer than 6 edges is not paired (two coarse edges
/// would enclose nothing). Returns the coarse edges, the old node in the
/// middle of each (if paired), and each region's walk of the coarse edges.
fn coarsen(mesh: &Mesh, fine: &[Edge], directed: &Directed) -> (Vec<Edge>, Vec<Option<usize>>, Directed) {
    let mut at: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (e, edge) in fine.iter().enumerate() {
        at.entry(edge.a).or_default().push(e);
        at.entry(edge.b).or_default().push(e);
    }
    let same = |i: usize, j: usize| fine[i].tag == fine[j].tag && fine[i].sides == fine[j].sides;
    let other = |e: usize, n: usize| if fine[e].a == n { fine[e].b } else { fine[e].a };
    let turns = |n: usize| {
        let (p, q, c) = (
            mesh.node(other(at[&n][0], n)),
            mesh.node(other(at[&n][1], n)),
            mesh.node(n),
        );
        let (u, v) = ([p[0] - c[0], p[1] - c[1]], [q[0] - c[0], q[1] - c[1]]);
        // Straight on: cos = −1; a turn of 20°: cos 160°.
        (u[0] * v[0] + u[1] * v[1]) / (u[0].hypot(u[1]) * v[0].hypot(v[1])) > (160f64).to_radians().cos()
    };
    let junction = |n: usize| at[&n].len() != 2 || !same(at[&n][0], at[&n][1]) || turns(n);
    let mut used = vec![false; fine.len()];
    let (mut coarse, mut mids, mut parts) = (Vec::new(), Vec::new(), Vec::new());
    let starts: Vec<usize> = at.keys().copied().filter(|&n| junction(n)).collect();
    // Curves from junctions first, then closed curves without one.
    let mut seeds: Vec<(usize, usize)> = starts
        .iter()
        .flat_map(|&n| at[&n].iter().map(move |&e| (n, e)))
        .collect();
    seeds.extend((0..fine.len()).map(|e| (fine[e].a, e)));
    for (start, first) in seeds {
        if used[first] {
            continue;
        }
        let (mut nodes, mut chain, mut cur, mut e) = (vec![start], Vec::new(), start, first);
        loop {
            used[e] = true;
            chain.push(e);
            cur = other(e, cur);
            nodes.push(cur);
            if junction(cur) {
                break;
            }
            match at[&cur].iter().copied().find(|&x| !used[x]) {
                Some(x) => e = x,
                None => break,
            }
        }
        let closed = nodes.first() == nodes.last() && !junction(start);
        let group = if closed && chain.len() < 6 { 1 } else { 2 };
        for (k, pair) in chain.chunks(group).enumerate() {
            let (a, b) = (nodes[group * k], nodes[group * k + pair.len()]);
            coarse.push(Edge {
                a,
                b,
                ..fine[pair[0]].clone()
            });
            mids.push((pair.len() == 2).then(|| nodes[group * k + 1]));
            parts.push((pair[0], nodes[group * k]));
        }
    }
    // A region walks a coarse edge the way it walks its first fine edge.
    let mut walks = Directed::new();
    for (r, list) in directed {
        let from: HashMap<usize, usize> = list.iter().map(|&(a, _, e)| (e, a)).collect();
        let mut out = Vec::new();
        for (c, edge) in coarse.iter().enumerate() {
            let (first, start) = parts[c];
            match from.get(&first) {
                Some(&a) if a == start => out.push((edge.a, edge.b, c)),
                Some(_) => out.push((edge.b, edge.a, c)),
                None => {}
            }
        }
        walks.insert(*r, out);
    }
    (coarse, mids, walks)
}

/// The closed loops of region `r`'s directed outline edges (counter-
/// clockwise around the region: outer loops positive, holes negative),
/// grouped into surfaces.
fn region_surfaces(
    mesh: &Mesh,
    r: u32,
    list: &[(usize, usize, usize)],
    edges: &[Edge],
) -> Result<Vec<Surface>, String> {
    let mut from: HashMap<usize, Vec<usize>> = HashMap::new();
    for (i, &(a, _, _)) in list.iter().enumerate() {
        from.entry(a).or_default().push(i);
    }
    if let Some((&n, _)) = from.iter().find(|(_, v)| v.len() > 1) {
        let p = mesh.node(n);
        return Err(format!(
            "region `{}` touches itself at ({:.6e}, {:.6e}); remeshing cannot outline it",
            mesh.regions[r as usize], p[0], p[1]
        ));
    }
    let mut used = vec![false; list.len()];
    let mut loops: Vec<(f64, Vec<i64>, Vec<usize>)> = Vec::new();
    for start in 0..list.len() {
        if used[start] {
            continue;
        }
        let (mut cur, mut signed, mut nodes, mut area) = (start, Vec::new(), Vec::new(), 0.0);
        while !used[cur] {
            used[cur] = true;
            let (a, b, e) = list[cur];
            signed.push(if edges[e].a == a { e as i64 + 1 } else { -(e as i64 + 1) });
            nodes.push(a);
            let (pa, pb) = (mesh.node(a), mesh.node(b));
            area += 0.5 * (pa[0] * pb[1] - pb[0] * pa[1]);
            cur = match from.get(&b) {
                Some(v) => v[0],
                None => {
                    return Err(format!(
                        "the outline of region `{}` is not closed",
                        mesh.regions[r as usize]
                    ))
                }
            };
        }
        loops.push((area, signed, nodes));
    }
    let (outer, holes): (Vec<_>, Vec<_>) = loops.into_iter().partition(|l| l.0 > 0.0);
    let mut surfaces: Vec<Surface> = outer
        .iter()
        .map(|l| Surface {
            region: r,
            loops: vec![l.1.clone()],
        })
        .collect();
    for h in holes {
        let p = mesh.node(h.2[0]);
        let owner = outer.iter().position(|o| contains(mesh, &o.2, p)).ok_or_else(|| {
            format!(
                "region `{}` has a hole outside its outer outline",
                mesh.regions[r as usize]
            )
        })?;
        surfaces[owner].loops.push(h.1);
    }
    Ok(surfaces)
}

/// Point-in-polygon (even-odd rule) for the polygon of `nodes`.
fn contains(mesh: &Mesh, nodes: &[usize], p: &[f64]) -> bool {
    let mut inside = false;
    for i in 0..nodes.len() {
        let (a, b) = (mesh.node(nodes[i]), mesh.node(nodes[(i + 1) % nodes.len()]));
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]) {
            inside = !inside;
        }
    }
    inside
}

/// The Gmsh script: the coarse outline's points with their local spacing,
/// one single-segment line per coarse edge, loops, surfaces, physical
/// groups by name, recombination and subdivision.
fn write_geo(mesh: &Mesh, edges: &[Edge], surfaces: &[Surface], max_size: Option<f64>, grid: &Grid) -> String {
    let mut spacing: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
    for e in edges {
        let (a, b) = (mesh.node(e.a), mesh.node(e.b));
        let h = (a[0] - b[0]).hypot(a[1] - b[1]);
        for n in [e.a, e.b] {
            let s = spacing.entry(n).or_insert((0.0, 0));
            *s = (s.0 + h, s.1 + 1);
        }
    }
    let point: BTreeMap<usize, usize> = spacing.keys().enumerate().map(|(i, &n)| (n, i + 1)).collect();
    let mut g = String::from("// Written by biofilm: a mesh outline at twice its spacing, meshed and subdivided.\n");
    for (&n, &(sum, count)) in &spacing {
        let p = grid.at(mesh.node(n));
        // Sizes to 6 digits: like the coordinates, the same for meshes equal to round-off.
        writeln!(
            g,
            "Point({}) = {{{:.17e}, {:.17e}, 0, {:.5e}}};",
            point[&n],
            p[0],
            p[1],
            sum / count as f64
        )
        .ok();
    }
    for (i, e) in edges.iter().enumerate() {
        writeln!(g, "Line({}) = {{{}, {}}};", i + 1, point[&e.a], point[&e.b]).ok();
        writeln!(g, "Transfinite Curve {{{}}} = 2;", i + 1).ok();
    }
    let join = |v: &[i64]| v.iter().map(i64::to_string).collect::<Vec<_>>().join(", ");
    let (mut next_loop, mut by_region): (usize, BTreeMap<u32, Vec<i64>>) = (1, BTreeMap::new());
    for (s, surface) in surfaces.iter().enumerate() {
        let mut ids = Vec::new();
        for l in &surface.loops {
            writeln!(g, "Curve Loop({next_loop}) = {{{}}};", join(l)).ok();
            ids.push(next_loop as i64);
            next_loop += 1;
        }
        writeln!(g, "Plane Surface({}) = {{{}}};", s + 1, join(&ids)).ok();
        by_region.entry(surface.region).or_default().push(s as i64 + 1);
    }
    for (r, ids) in by_region {
        writeln!(
            g,
            "Physical Surface(\"{}\") = {{{}}};",
            mesh.regions[r as usize],
            join(&ids)
        )
        .ok();
    }
    let mut by_tag: BTreeMap<u32, Vec<i64>> = BTreeMap::new();
    for (i, e) in edges.iter().enumerate() {
        if let Some(t) = e.tag {
            by_tag.entry(t).or_default().push(i as i64 + 1);
        }
    }
    for (t, ids) in by_tag {
        writeln!(
            g,
            "Physical Curve(\"{}\") = {{{}}};",
            mesh.boundaries[t as usize],
            join(&ids)
        )
        .ok();
    }
    g.push_str("Mesh.Algorithm = 6;\nMesh.RecombineAll = 1;\nMesh.RecombinationAlgorithm = 1;\n");
    g.push_str("Mesh.SubdivisionAlgorithm = 1;\n");
    g.push_str("Mesh.MeshSizeFromPoints = 1;\nMesh.MeshSizeExtendFromBoundary = 1;\nMesh.MeshSizeFromCurvature = 0;\n");
    g.push_str("Mesh.Smoothing = 10;\nMesh.SaveAll = 0;\nMesh.Binary = 0;\nGeneral.NumThreads = 1;\n");
    if let Some(h) = max_size {
        // The coarse mesh is subdivided once.
        writeln!(g, "Mesh.MeshSizeMax = {:.5e};", 2.0 * h).ok();
    }
    g
}

/// `new` with the region and boundary lists of `old` (same names, same
/// ids; names the new mesh lacks stay, unused).
fn with_names_of(mut new: Mesh, old: &Mesh) -> Result<Mesh, String> {
    let remap = |names: &[String], wanted: &[String]| -> Result<Vec<u32>, String> {
        names
            .iter()
            .map(|n| {
                wanted
                    .iter()
                    .position(|w| w == n)
                    .map(|i| i as u32)
                    .ok_or_else(|| format!("gmsh returned `{n}`, which the old mesh does not have"))
            })
            .collect()
    };
    let regions = remap(&new.regions, &old.regions)?;
    let tags = remap(&new.boundaries, &old.boundaries)?;
    new.cell_region.iter_mut().for_each(|r| *r = regions[*r as usize]);
    new.face_tag.iter_mut().for_each(|t| *t = tags[*t as usize]);
    new.regions = old.regions.clone();
    new.boundaries = old.boundaries.clone();
    Ok(new)
}

/// The Gmsh executable: `$BIOFILM_GMSH`, else `gmsh` on the path.
pub fn default_gmsh() -> PathBuf {
    std::env::var_os("BIOFILM_GMSH").map_or_else(|| PathBuf::from("gmsh"), PathBuf::from)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};

    /// A channel with a finger-shaped region on its floor.
    pub(crate) fn finger(refine: u32) -> Mesh {
        build(&BlockSpec {
            axes: vec![
                Axis {
                    points: vec![0.0, 0.2, 0.24, 0.6],
                    cells: vec![5, 3, 9],
                    grading: Vec::new(),
                },
                Axis {
                    points: vec![0.0, 0.1, 0.3],
                    cells: vec![5, 5],
                    grading: Vec::new(),
                },
            ],
            refine,
            default_region: "fluid".into(),
            regions: vec![BoxRegion::new("biofilm", vec![0.2, 0.0], vec![0.24, 0.1])],
            holes: Vec::new(),
            interface_name: "interface".into(),
        })
    }

    #[test]
    fn the_outline_names_every_region_and_tag_at_twice_its_spacing() {
        let mesh = finger(0);
        let plan = plan(&mesh, None).unwrap();
        let geo = &plan.geo;
        for name in ["left", "right", "bottom", "top", "interface"] {
            assert!(
                geo.contains(&format!("Physical Curve(\"{name}\")")),
                "{name} missing:\n{geo}"
            );
        }
        for name in ["fluid", "biofilm"] {
            assert!(geo.contains(&format!("Physical Surface(\"{name}\")")), "{name} missing");
        }
        // Curves between junctions (corners, the finger's feet and top
        // corners): floor 5, 3 and 9 edges, right 10, top 17, left 10,
        // interface 5, 3, 5; in pairs, 3 + 2 + 5 + 5 + 9 + 5 + 3 + 2 + 3 = 37
        // lines with 30 midpoints, and the 66 outline nodes are the 36
        // points and those 30 midpoints (each point snapped back too).
        assert_eq!(geo.matches("Line(").count(), 37);
        assert_eq!(geo.matches("Point(").count(), 36);
        assert_eq!(plan.snaps.len(), 30 + 36);
        assert_eq!(geo.matches("Transfinite Curve").count(), 37);
        // One loop per region: the finger's and the fluid's (the finger is on the floor).
        assert_eq!(geo.matches("Curve Loop(").count(), 2);
    }

    #[test]
    fn a_face_tag_inside_a_region_is_refused() {
        let mut mesh = finger(0);
        // Tag an inner face of the fluid.
        let c = (0..mesh.n_cells()).find(|&c| mesh.cell_region[c] == 0).unwrap();
        let n = mesh.cell(c).to_vec();
        mesh.faces.extend([n[1], n[2]]);
        mesh.face_tag.push(0);
        mesh.face_cell.push(c);
        assert!(plan(&mesh, None).err().unwrap().contains("inside region"));
    }

    /// `old` remeshed by Gmsh in a scratch folder of its own.
    fn remeshed(old: &Mesh, name: &str) -> Mesh {
        let dir = std::env::temp_dir().join(format!("biofilm-remesh-{name}-{}", std::process::id()));
        let opts = RemeshOptions {
            max_size: None,
            gmsh: default_gmsh(),
        };
        let new = remesh(old, &opts, &dir).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        new
    }

    /// Γ's node positions (to 1e-12), sorted.
    fn interface_nodes(m: &Mesh) -> Vec<(i64, i64)> {
        let tag = m.boundary_id("interface").unwrap();
        let mut p: Vec<(i64, i64)> = (0..m.n_faces())
            .filter(|&f| m.face_tag[f] == tag)
            .flat_map(|f| m.face(f).to_vec())
            .map(|n| {
                (
                    (m.node(n)[0] * 1e12).round() as i64,
                    (m.node(n)[1] * 1e12).round() as i64,
                )
            })
            .collect();
        p.sort_unstable();
        p.dedup();
        p
    }

    /// Gmsh fills the finger's outline with quadrilaterals: the same
    /// regions (areas to round-off), the same tagged faces, the same
    /// interface nodes, no inverted cell.
    #[test]
    fn gmsh_remeshes_the_finger_keeping_its_outline() {
        let old = finger(1);
        let new = remeshed(&old, "finger");
        assert_eq!(new.regions, old.regions);
        assert_eq!(new.boundaries, old.boundaries);
        assert_eq!(new.boundary_face_counts(), old.boundary_face_counts());
        assert!(new.min_corner_jacobian() > 0.0);
        let area = |m: &Mesh| {
            let ones = vec![1.0; m.n_nodes()];
            crate::fem::assembly::region_integrals_of_nodal_field(m, &m.coords, &ones)
        };
        for (a, b) in area(&old).iter().zip(area(&new)) {
            // Round-off of a sum over a thousand cells.
            assert!((a - b).abs() <= 1e-12 * a, "{a} vs {b}");
        }
        assert_eq!(interface_nodes(&old), interface_nodes(&new));
        assert_ne!(new.n_cells(), old.n_cells(), "a new interior");
    }

    /// Odd curves (the coarse finger's interface is 5, 3 and 5 edges
    /// between its corners) keep every old node and gain one each; the
    /// corners are junctions, not cut and snapped back.
    #[test]
    fn odd_curves_keep_their_nodes_and_gain_one_each() {
        let old = finger(0);
        let new = remeshed(&old, "odd");
        assert!(new.min_corner_jacobian() > 0.0);
        let (before, after) = (interface_nodes(&old), interface_nodes(&new));
        assert!(
            before.iter().all(|p| after.binary_search(p).is_ok()),
            "every old Γ node kept"
        );
        assert_eq!(after.len(), before.len() + 3);
    }

    #[test]
    fn three_d_is_refused() {
        let mut mesh = finger(0);
        mesh.dim = 3;
        assert!(plan(&mesh, None).err().unwrap().contains("2D"));
    }
}
