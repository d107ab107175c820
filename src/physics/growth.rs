//! The slow time scale: the growth law (19) on the interface and the data
//! of the growth step (20)–(22).
//!
//! Everything here works on the whole mesh ([`Mesh`], the same on every
//! rank) by node index of that mesh: the growth step is computed on rank 0
//! from gathered interface data, and the mesh-motion solve that follows is
//! distributed (see `coupling::multiscale`).

use crate::case::{GrowthSection, ReferencePressure, StressMeasureKind};
use crate::mesh::{corner_jacobian_min, Mesh};
use std::collections::BTreeMap;

/// v_g = K1 J − K2 |σ| − K3 |τ| along the outward normal of the biofilm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrowthLaw {
    /// Per unit substrate flux into the biofilm (m³/mol: (m/s)/(mol/m²/s)).
    pub k1: f64,
    /// Per unit normal stress in tension (σ > 0) and compression (m/(Pa s)).
    pub k2_tension: f64,
    pub k2_compression: f64,
    /// Per unit shear stress (m/(Pa s)).
    pub k3: f64,
    /// Threshold erosion (detachment), if any.
    pub erosion: Option<ThresholdErosion>,
}

/// Where |τ| exceeds `shear_strength` or σ (tension) `normal_strength`,
/// the interface retreats by `speed` (m/s) on top of the growth law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdErosion {
    pub shear_strength: f64,
    pub normal_strength: f64,
    pub speed: f64,
}

impl GrowthLaw {
    /// The law of `[growth]`, with the threshold erosion of `[detachment]`.
    pub fn of_case(g: &GrowthSection, d: Option<&crate::case::DetachmentSection>) -> GrowthLaw {
        let erosion = d.filter(|d| d.erosion_speed > 0.0).map(|d| ThresholdErosion {
            shear_strength: d.shear_strength.unwrap_or(f64::INFINITY),
            normal_strength: d.normal_strength.unwrap_or(f64::INFINITY),
            speed: d.erosion_speed,
        });
        GrowthLaw {
            k1: g.k1,
            k2_tension: g.k2,
            k2_compression: g.k2_compression.unwrap_or(g.k2),
            k3: g.k3,
            erosion,
        }
    }

    /// Growth speed (m/s; negative = erosion) at a node with substrate flux
    /// `j` into the biofilm (mol m⁻² s⁻¹), fluid normal stress `sigma`
    /// (Pa, tension positive) and shear stress `tau` (Pa).
    pub fn speed(&self, j: f64, sigma: f64, tau: f64) -> f64 {
        let k2 = if sigma >= 0.0 {
            self.k2_tension
        } else {
            self.k2_compression
        };
        let eroded = self
            .erosion
            .filter(|e| tau.abs() > e.shear_strength || sigma > e.normal_strength)
            .map_or(0.0, |e| e.speed);
        self.k1 * j - k2 * sigma.abs() - self.k3 * tau.abs() - eroded
    }
}

/// What the growth law's σ and τ are, computed from the fluid force on
/// each Γ node (see `Fsi::interface_stress`).
#[derive(Debug, Clone, PartialEq)]
pub struct StressMeasure {
    /// `None`: the traction, force over the node's lumped area (Pa).
    /// `Some(s)`: the nodal force times `s` (N): the slab depth for the
    /// line forces of plane problems, 1 in 3D.
    pub nodal_force_scale: Option<f64>,
    /// The pressure level σ is measured from.
    pub reference: PressureReference,
}

/// The pressure that counts as zero normal stress.
#[derive(Debug, Clone, PartialEq)]
pub enum PressureReference {
    /// A fixed level (Pa) on the outflow's scale.
    Level(f64),
    /// The mean pressure over Γ at each step.
    InterfaceMean,
    /// The pressure at the fluid node nearest this point.
    Point(Vec<f64>),
}

impl StressMeasure {
    /// The traction with the pressure on the outflow's scale.
    pub fn traction() -> StressMeasure {
        StressMeasure {
            nodal_force_scale: None,
            reference: PressureReference::Level(0.0),
        }
    }

    pub fn of_case(g: &GrowthSection, dim: usize) -> StressMeasure {
        let nodal_force_scale = match g.stress_measure {
            StressMeasureKind::Traction => None,
            StressMeasureKind::NodalForce => Some(if dim == 2 { g.depth } else { 1.0 }),
        };
        let reference = match &g.reference_pressure {
            ReferencePressure::Level(p) => PressureReference::Level(*p),
            ReferencePressure::InterfaceMean => PressureReference::InterfaceMean,
            ReferencePressure::Point(x) => PressureReference::Point(x.clone()),
        };
        StressMeasure {
            nodal_force_scale,
            reference,
        }
    }
}

/// Nodal J, σ, τ on the interface, by mesh node (zero off Γ).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InterfaceData {
    pub flux: Vec<f64>,
    pub normal_stress: Vec<f64>,
    pub shear_stress: Vec<f64>,
}

impl InterfaceData {
    pub fn zeros(n_nodes: usize) -> InterfaceData {
        InterfaceData {
            flux: vec![0.0; n_nodes],
            normal_stress: vec![0.0; n_nodes],
            shear_stress: vec![0.0; n_nodes],
        }
    }

    /// self += w · other (for averages over an inner loop).
    pub fn add_scaled(&mut self, w: f64, other: &InterfaceData) {
        for (a, b) in [
            (&mut self.flux, &other.flux),
            (&mut self.normal_stress, &other.normal_stress),
            (&mut self.shear_stress, &other.shear_stress),
        ] {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += w * y);
        }
    }
}

/// Outward normal of a face (length = its area, or length in 2D) from its
/// node coordinates, oriented away from the point `inside`.
fn face_area_vector(dim: usize, x: &[&[f64]], inside: &[f64]) -> [f64; 3] {
    let mut n = [0.0; 3];
    if dim == 2 {
        let t = [x[1][0] - x[0][0], x[1][1] - x[0][1]];
        n[0] = t[1];
        n[1] = -t[0];
    } else {
        // Half the cross product of the diagonals: exact for planar quads.
        let p: Vec<f64> = (0..3).map(|i| x[2][i] - x[0][i]).collect();
        let q: Vec<f64> = (0..3).map(|i| x[3][i] - x[1][i]).collect();
        n = [
            0.5 * (p[1] * q[2] - p[2] * q[1]),
            0.5 * (p[2] * q[0] - p[0] * q[2]),
            0.5 * (p[0] * q[1] - p[1] * q[0]),
        ];
    }
    let centre: Vec<f64> = (0..dim)
        .map(|i| x.iter().map(|p| p[i]).sum::<f64>() / x.len() as f64)
        .collect();
    let out: f64 = (0..dim).map(|i| n[i] * (centre[i] - inside[i])).sum();
    if out < 0.0 {
        n.iter_mut().for_each(|v| *v = -*v);
    }
    n
}

fn cell_centroid(mesh: &Mesh, c: usize) -> Vec<f64> {
    let nodes = mesh.cell(c);
    (0..mesh.dim)
        .map(|i| nodes.iter().map(|&n| mesh.node(n)[i]).sum::<f64>() / nodes.len() as f64)
        .collect()
}

/// Which cell of the mesh lies on the biofilm side of each face: the
/// face's cell, or its neighbour across the face.
fn biofilm_cell_of_faces(mesh: &Mesh, is_biofilm: &[bool]) -> Vec<Option<usize>> {
    let npf = crate::mesh::nodes_per_face(mesh.dim);
    // Cells by sorted face key, for the neighbour lookup.
    let mut by_key: BTreeMap<[usize; 4], Vec<usize>> = BTreeMap::new();
    let wanted: std::collections::BTreeSet<[usize; 4]> = (0..mesh.n_faces())
        .map(|f| crate::mesh::face_key(mesh.face(f)))
        .collect();
    for c in 0..mesh.n_cells() {
        let cell = mesh.cell(c);
        for lf in crate::mesh::cell_faces(mesh.dim) {
            let nodes: Vec<usize> = lf.iter().map(|&a| cell[a]).collect();
            let key = crate::mesh::face_key(&nodes[..npf]);
            if wanted.contains(&key) {
                by_key.entry(key).or_default().push(c);
            }
        }
    }
    (0..mesh.n_faces())
        .map(|f| {
            by_key[&crate::mesh::face_key(mesh.face(f))]
                .iter()
                .copied()
                .find(|&c| is_biofilm[mesh.cell_region[c] as usize])
        })
        .collect()
}

/// Area-weighted unit normals, pointing out of the biofilm, at the nodes of
/// the faces tagged `tag` that border a biofilm cell; by mesh node.
pub fn biofilm_normals(mesh: &Mesh, tag: u32, is_biofilm: &[bool]) -> BTreeMap<usize, Vec<f64>> {
    let d = mesh.dim;
    let owner = biofilm_cell_of_faces(mesh, is_biofilm);
    let mut acc: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for f in (0..mesh.n_faces()).filter(|&f| mesh.face_tag[f] == tag) {
        let Some(c) = owner[f] else { continue };
        let nodes = mesh.face(f);
        let x: Vec<&[f64]> = nodes.iter().map(|&n| mesh.node(n)).collect();
        let n = face_area_vector(d, &x, &cell_centroid(mesh, c));
        for &node in nodes {
            let a = acc.entry(node).or_insert_with(|| vec![0.0; d]);
            for i in 0..d {
                a[i] += n[i] / nodes.len() as f64;
            }
        }
    }
    for v in acc.values_mut() {
        let len = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= len);
    }
    acc
}

/// The coordinate axes normal to the slip faces each node lies on.
fn slip_axes(mesh: &Mesh, slip_tags: &[u32]) -> BTreeMap<usize, Vec<usize>> {
    let mut out: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for f in (0..mesh.n_faces()).filter(|&f| slip_tags.contains(&mesh.face_tag[f])) {
        let nodes = mesh.face(f);
        let x0 = mesh.node(nodes[0]);
        let axis = (0..mesh.dim).find(|&i| {
            nodes
                .iter()
                .all(|&n| (mesh.node(n)[i] - x0[i]).abs() <= 1e-10 * (1.0 + x0[i].abs()))
        });
        if let Some(i) = axis {
            for &n in nodes {
                let a = out.entry(n).or_default();
                if !a.contains(&i) {
                    a.push(i);
                }
            }
        }
    }
    out
}

fn nodes_of_tags(mesh: &Mesh, tags: &[u32]) -> std::collections::BTreeSet<usize> {
    (0..mesh.n_faces())
        .filter(|&f| tags.contains(&mesh.face_tag[f]))
        .flat_map(|f| mesh.face(f).to_vec())
        .collect()
}

/// Tags of the growth step, as boundary ids of the mesh.
#[derive(Debug, Clone)]
pub struct GrowthTags {
    /// The whole interface Γ and the part Γ_g that moves.
    pub interface: u32,
    pub grow: u32,
    pub fixed: Vec<u32>,
    pub slip: Vec<u32>,
}

/// Growth speeds at the nodes of Γ_g (faces tagged `tag`), smoothed by
/// `passes` sweeps of v_a ← v_a + w_a Σ_b (v_b − v_a) over the nodes b
/// joined to a by a face edge of Γ_g, with w_a = ¼ (1/k for a node with
/// k > 4 neighbours, so that each sweep stays a convex combination). In
/// 2D that is v_a ← ½ v_a + ½ mean of its two neighbours (¾ v_a + ¼ v_b
/// at an end of Γ_g); in 3D the edge weight is the same, so data that do
/// not vary through a slab's depth are smoothed exactly as in the plane
/// problem, however many layers the slab has. A node of a 3D surface with
/// four neighbours keeps none of its own value, so a sweep does not damp
/// a checkerboard of values (it flips it). The nodal stresses of a convex corner are singular (the
/// corner node's force over its lumped area grows as the mesh is
/// refined); a few sweeps spread that over the neighbouring nodes so the
/// mesh can follow.
pub fn speeds(mesh: &Mesh, tag: u32, law: &GrowthLaw, data: &InterfaceData, passes: usize) -> BTreeMap<usize, f64> {
    let mut neighbours: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for f in (0..mesh.n_faces()).filter(|&f| mesh.face_tag[f] == tag) {
        let nodes = mesh.face(f);
        for (i, &a) in nodes.iter().enumerate() {
            // Face edges: consecutive nodes of the face (a segment in 2D).
            let nb = neighbours.entry(a).or_default();
            for b in [nodes[(i + 1) % nodes.len()], nodes[(i + nodes.len() - 1) % nodes.len()]] {
                if b != a && !nb.contains(&b) {
                    nb.push(b);
                }
            }
        }
    }
    let mut v: BTreeMap<usize, f64> = neighbours
        .keys()
        .map(|&n| (n, law.speed(data.flux[n], data.normal_stress[n], data.shear_stress[n])))
        .collect();
    for _ in 0..passes {
        v = neighbours
            .iter()
            .map(|(&n, nb)| {
                let w = if nb.len() > 4 { 1.0 / nb.len() as f64 } else { 0.25 };
                let own = 1.0 - w * nb.len() as f64;
                (n, own * v[&n] + w * nb.iter().map(|m| v[m]).sum::<f64>())
            })
            .collect();
    }
    v
}

/// The growth displacement d̃ = Δt_bio v_g n at the nodes of Γ_g (by mesh
/// node, D components), with v_g the nodal `speeds`. Nodes on a slip
/// boundary keep only their tangential part (they slide along it), nodes
/// on a fixed boundary do not move.
pub fn growth_displacement(
    mesh: &Mesh,
    speeds: &BTreeMap<usize, f64>,
    dt_bio: f64,
    tags: &GrowthTags,
    is_biofilm: &[bool],
) -> BTreeMap<usize, Vec<f64>> {
    let normals = biofilm_normals(mesh, tags.grow, is_biofilm);
    let slip = slip_axes(mesh, &tags.slip);
    let fixed = nodes_of_tags(mesh, &tags.fixed);
    normals
        .into_iter()
        .map(|(n, normal)| {
            let v = speeds[&n];
            let mut d: Vec<f64> = normal.iter().map(|c| dt_bio * v * c).collect();
            if fixed.contains(&n) {
                d.iter_mut().for_each(|x| *x = 0.0);
            }
            for &axis in slip.get(&n).map_or(&[][..], |a| &a[..]) {
                d[axis] = 0.0;
            }
            (n, d)
        })
        .collect()
}

/// Prescribed displacement components of the growth step's mesh motion,
/// by mesh node × D + component: d̃ on Γ_g, zero on the rest of Γ and on
/// the biofilm's other boundaries, zero on the fixed boundaries, zero
/// normal component on the slip boundaries. With Γ prescribed the
/// pseudo-elastic problem on the whole mesh splits into the structure
/// solve (20) and the fluid solve (21).
pub fn mesh_motion_constraints(
    mesh: &Mesh,
    tags: &GrowthTags,
    is_biofilm: &[bool],
    growth: &BTreeMap<usize, Vec<f64>>,
) -> BTreeMap<usize, f64> {
    let d = mesh.dim;
    let mut out: BTreeMap<usize, f64> = BTreeMap::new();
    for n in nodes_of_tags(mesh, &[tags.interface, tags.grow]) {
        for i in 0..d {
            out.insert(n * d + i, growth.get(&n).map_or(0.0, |g| g[i]));
        }
    }
    let slip = slip_axes(mesh, &tags.slip);
    // The biofilm's own boundary faces (other than Γ): fixed or sliding.
    let owner = biofilm_cell_of_faces(mesh, is_biofilm);
    let mut fixed: std::collections::BTreeSet<usize> = nodes_of_tags(mesh, &tags.fixed);
    for f in 0..mesh.n_faces() {
        let t = mesh.face_tag[f];
        if owner[f].is_some() && t != tags.interface && t != tags.grow && !tags.slip.contains(&t) {
            fixed.extend(mesh.face(f).iter().copied());
        }
    }
    for n in fixed {
        for i in 0..d {
            out.entry(n * d + i).or_insert(0.0);
        }
    }
    for (n, axes) in slip {
        for a in axes {
            out.entry(n * d + a).or_insert(0.0);
        }
    }
    out
}

/// Mesh quality: the smallest ratio over cells of the smallest corner
/// Jacobian after and before a move, and the largest cell aspect ratio
/// (longest over shortest edge) after it.
pub fn quality_after_move(mesh: &Mesh, moved: &[f64]) -> (f64, f64) {
    let d = mesh.dim;
    let (mut ratio, mut aspect) = (f64::INFINITY, 1.0f64);
    let edges: &[(usize, usize)] = if d == 2 {
        &[(0, 1), (1, 2), (2, 3), (3, 0)]
    } else {
        &[
            (0, 1),
            (1, 2),
            (2, 3),
            (3, 0),
            (4, 5),
            (5, 6),
            (6, 7),
            (7, 4),
            (0, 4),
            (1, 5),
            (2, 6),
            (3, 7),
        ]
    };
    for c in 0..mesh.n_cells() {
        let nodes = mesh.cell(c);
        let before: Vec<&[f64]> = nodes.iter().map(|&n| mesh.node(n)).collect();
        let after: Vec<&[f64]> = nodes.iter().map(|&n| &moved[n * d..(n + 1) * d]).collect();
        let j0 = corner_jacobian_min(d, &before);
        let j1 = corner_jacobian_min(d, &after);
        ratio = ratio.min(j1 / j0);
        let len = |&(a, b): &(usize, usize)| -> f64 {
            (0..d).map(|i| (after[a][i] - after[b][i]).powi(2)).sum::<f64>().sqrt()
        };
        let (lo, hi) = edges
            .iter()
            .map(len)
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), l| (lo.min(l), hi.max(l)));
        aspect = aspect.max(hi / lo);
    }
    (ratio, aspect)
}

/// The nodes of the faces tagged `tag` in order along the interface: in
/// 2D the chain of its segments (from the end with the smallest x); in 3D
/// sorted by coordinates.
pub fn interface_node_order(mesh: &Mesh, tag: u32) -> Vec<usize> {
    let faces: Vec<usize> = (0..mesh.n_faces()).filter(|&f| mesh.face_tag[f] == tag).collect();
    let mut nodes: Vec<usize> = faces.iter().flat_map(|&f| mesh.face(f).to_vec()).collect();
    nodes.sort_unstable();
    nodes.dedup();
    let by_x = |a: &usize, b: &usize| {
        let (pa, pb) = (mesh.node(*a), mesh.node(*b));
        pa.partial_cmp(pb).unwrap_or(std::cmp::Ordering::Equal)
    };
    if mesh.dim != 2 {
        nodes.sort_by(by_x);
        return nodes;
    }
    let mut next: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for &f in &faces {
        let s = mesh.face(f);
        next.entry(s[0]).or_default().push(s[1]);
        next.entry(s[1]).or_default().push(s[0]);
    }
    // Start at an end of the chain (one neighbour), else anywhere.
    let mut ends: Vec<usize> = next.iter().filter(|(_, v)| v.len() == 1).map(|(&k, _)| k).collect();
    ends.sort_by(by_x);
    let mut order = Vec::with_capacity(nodes.len());
    let mut seen = std::collections::BTreeSet::new();
    let mut starts: Vec<usize> = ends.into_iter().chain(nodes.iter().copied()).collect();
    starts.dedup();
    for s in starts {
        if seen.contains(&s) {
            continue;
        }
        let mut cur = s;
        loop {
            seen.insert(cur);
            order.push(cur);
            match next[&cur].iter().find(|n| !seen.contains(n)) {
                Some(&n) => cur = n,
                None => break,
            }
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};

    fn law() -> GrowthLaw {
        GrowthLaw {
            k1: 2.0,
            k2_tension: 0.5,
            k2_compression: 0.25,
            k3: 0.1,
            erosion: None,
        }
    }

    #[test]
    fn threshold_erosion_acts_only_past_a_strength() {
        let l = GrowthLaw {
            erosion: Some(ThresholdErosion {
                shear_strength: 1.0,
                normal_strength: 2.0,
                speed: 5.0,
            }),
            ..law()
        };
        let plain = law();
        // Below both strengths: the growth law alone.
        assert_eq!(l.speed(1.0, 1.5, 0.5), plain.speed(1.0, 1.5, 0.5));
        // Past the shear strength (either sign), or the tensile strength: 5 m/s more erosion.
        assert_eq!(l.speed(1.0, 0.0, -1.5), plain.speed(1.0, 0.0, -1.5) - 5.0);
        assert_eq!(l.speed(1.0, 2.5, 0.0), plain.speed(1.0, 2.5, 0.0) - 5.0);
        // Compression does not erode by the threshold.
        assert_eq!(l.speed(1.0, -9.0, 0.0), plain.speed(1.0, -9.0, 0.0));
    }

    #[test]
    fn speed_is_the_growth_law() {
        let l = law();
        assert_eq!(l.speed(3.0, 0.0, 0.0), 6.0);
        // Tension and compression erode with their own coefficients.
        assert_eq!(l.speed(0.0, 2.0, 0.0), -1.0);
        assert_eq!(l.speed(0.0, -2.0, 0.0), -0.5);
        // Shear erodes whatever its sign.
        assert_eq!(l.speed(0.0, 0.0, -10.0), -1.0);
        assert_eq!(l.speed(1.0, 2.0, 10.0), 2.0 - 1.0 - 1.0);
    }

    /// A biofilm block [0.4, 0.6] × [0, 0.2] on the floor of [0, 1] × [0, 1].
    fn block_mesh(dim: usize) -> Mesh {
        let mut axes = vec![
            Axis {
                points: vec![0.0, 0.4, 0.6, 1.0],
                cells: vec![2, 2, 2],
                grading: vec![1.0; 3],
            },
            Axis {
                points: vec![0.0, 0.2, 1.0],
                cells: vec![2, 3],
                grading: vec![1.0; 2],
            },
        ];
        let (mut min, mut max) = (vec![0.4, 0.0], vec![0.6, 0.2]);
        if dim == 3 {
            axes.push(Axis {
                points: vec![0.0, 0.1],
                cells: vec![1],
                grading: vec![1.0],
            });
            min.push(0.0);
            max.push(0.1);
        }
        build(&BlockSpec {
            axes,
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion {
                name: "biofilm".into(),
                min,
                max,
            }],
            holes: vec![],
            interface_name: "interface".into(),
        })
    }

    /// The 3D block of [`block_mesh`] as a slab of `layers` cells through
    /// its depth 0.1.
    fn slab_mesh(layers: usize) -> Mesh {
        let axis = |points: Vec<f64>, cells: Vec<usize>| Axis {
            grading: vec![1.0; cells.len()],
            points,
            cells,
        };
        build(&BlockSpec {
            axes: vec![
                axis(vec![0.0, 0.4, 0.6, 1.0], vec![2, 2, 2]),
                axis(vec![0.0, 0.2, 1.0], vec![2, 3]),
                axis(vec![0.0, 0.1], vec![layers]),
            ],
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion {
                name: "biofilm".into(),
                min: vec![0.4, 0.0, 0.0],
                max: vec![0.6, 0.2, 0.1],
            }],
            holes: vec![],
            interface_name: "interface".into(),
        })
    }

    #[test]
    fn a_slab_smooths_depth_independent_speeds_as_the_plane_problem() {
        let plane = block_mesh(2);
        let spike = |x: &[f64]| 2.0 + if x[0] == 0.4 && x[1] == 0.2 { -50.0 } else { 3.0 * x[1] };
        let smoothed = |mesh: &Mesh| {
            let tag = mesh.boundary_id("interface").unwrap();
            let mut data = InterfaceData::zeros(mesh.n_nodes());
            for n in 0..mesh.n_nodes() {
                data.flux[n] = spike(mesh.node(n)) / 2.0;
            }
            let v = speeds(mesh, tag, &law(), &data, 3);
            v.into_iter()
                .map(|(n, s)| ((mesh.node(n)[0].to_bits(), mesh.node(n)[1].to_bits()), s))
                .collect::<Vec<_>>()
        };
        let by_xy: BTreeMap<(u64, u64), f64> = smoothed(&plane).into_iter().collect();
        for layers in [1, 2, 3] {
            let slab = smoothed(&slab_mesh(layers));
            assert_eq!(slab.len(), by_xy.len() * (layers + 1));
            for (xy, s) in slab {
                let want = by_xy[&xy];
                assert!((s - want).abs() <= 1e-14 * want.abs(), "{layers} layers: {s} vs {want}");
            }
        }
    }

    fn biofilm_flags(mesh: &Mesh) -> Vec<bool> {
        mesh.regions.iter().map(|r| r == "biofilm").collect()
    }

    #[test]
    fn normals_point_out_of_the_biofilm_in_2d_and_3d() {
        for dim in [2, 3] {
            let mesh = block_mesh(dim);
            let tag = mesh.boundary_id("interface").unwrap();
            let normals = biofilm_normals(&mesh, tag, &biofilm_flags(&mesh));
            assert!(!normals.is_empty());
            for (n, v) in &normals {
                let x = mesh.node(*n);
                assert!((v.iter().map(|c| c * c).sum::<f64>() - 1.0).abs() < 1e-12);
                // Out of the block: away from its centre (0.5, 0.1).
                let out = v[0] * (x[0] - 0.5) + v[1] * (x[1] - 0.1);
                assert!(out > 0.0, "node {x:?} normal {v:?}");
                // Mid-top nodes point straight up; mid-side nodes sideways.
                if (x[1] - 0.2).abs() < 1e-12 && (x[0] - 0.5).abs() < 1e-12 {
                    assert!((v[1] - 1.0).abs() < 1e-12);
                }
                if (x[0] - 0.4).abs() < 1e-12 && (x[1] - 0.1).abs() < 1e-12 {
                    assert!((v[0] + 1.0).abs() < 1e-12);
                }
                if dim == 3 {
                    assert!(v[2].abs() < 1e-12, "a slab's normals lie in the plane");
                }
            }
        }
    }

    #[test]
    fn growth_displacement_follows_the_normal_and_slides_on_slip_walls() {
        let mesh = block_mesh(2);
        let tags = GrowthTags {
            interface: mesh.boundary_id("interface").unwrap(),
            grow: mesh.boundary_id("interface").unwrap(),
            fixed: vec![],
            slip: vec![mesh.boundary_id("bottom").unwrap()],
        };
        let flags = biofilm_flags(&mesh);
        let mut data = InterfaceData::zeros(mesh.n_nodes());
        data.flux.iter_mut().for_each(|j| *j = 1.0);
        let v = speeds(&mesh, tags.grow, &law(), &data, 0);
        let g = growth_displacement(&mesh, &v, 0.5, &tags, &flags);
        for (n, d) in &g {
            let x = mesh.node(*n);
            let len = d.iter().map(|c| c * c).sum::<f64>().sqrt();
            if x[1] == 0.0 {
                // The foot of the side wall slides along the floor.
                assert!(d[1] == 0.0 && (d[0].abs() - 1.0).abs() < 1e-12, "{x:?} {d:?}");
            } else {
                assert!((len - 1.0).abs() < 1e-12, "|d̃| = Δt_bio k1 J = 1 at {x:?}");
            }
        }
        let c = mesh_motion_constraints(&mesh, &tags, &flags, &g);
        // Every interface node is prescribed in both components.
        for n in g.keys() {
            assert!(c.contains_key(&(n * 2)) && c.contains_key(&(n * 2 + 1)));
        }
        // Floor nodes: only the vertical component is held.
        let floor: Vec<usize> = (0..mesh.n_nodes())
            .filter(|&n| mesh.node(n)[1] == 0.0 && !g.contains_key(&n))
            .collect();
        assert!(!floor.is_empty());
        for n in floor {
            assert_eq!(c.get(&(n * 2 + 1)), Some(&0.0));
            assert!(!c.contains_key(&(n * 2)));
        }
    }

    #[test]
    fn smoothing_spreads_a_spike_and_keeps_a_uniform_speed() {
        let mesh = block_mesh(2);
        let tag = mesh.boundary_id("interface").unwrap();
        let mut data = InterfaceData::zeros(mesh.n_nodes());
        data.flux.iter_mut().for_each(|j| *j = 1.0);
        let uniform = speeds(&mesh, tag, &law(), &data, 3);
        assert!(uniform.values().all(|v| (v - 2.0).abs() < 1e-14));
        // A shear spike at the corner (0.4, 0.2).
        let corner = (0..mesh.n_nodes()).find(|&n| mesh.node(n) == [0.4, 0.2]).unwrap();
        data.shear_stress[corner] = 100.0;
        let raw = speeds(&mesh, tag, &law(), &data, 0);
        let smooth = speeds(&mesh, tag, &law(), &data, 2);
        assert_eq!(raw[&corner], 2.0 - 10.0);
        assert!(smooth[&corner] > raw[&corner] && smooth[&corner] < 2.0);
        // Each sweep is a convex combination: no new extremes, and the
        // corner's neighbours now erode too.
        let range = |m: &BTreeMap<usize, f64>| {
            m.values().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
        };
        let ((lo0, hi0), (lo1, hi1)) = (range(&raw), range(&smooth));
        assert!(lo1 >= lo0 && hi1 <= hi0);
        let neighbours: Vec<usize> = raw
            .keys()
            .copied()
            .filter(|&n| {
                let x = mesh.node(n);
                ((x[0] - 0.4).abs() < 1e-12 && (x[1] - 0.1).abs() < 1e-12)
                    || ((x[0] - 0.5).abs() < 1e-12 && (x[1] - 0.2).abs() < 1e-12)
            })
            .collect();
        assert_eq!(neighbours.len(), 2);
        assert!(neighbours.iter().all(|n| smooth[n] < 2.0 && raw[n] == 2.0));
    }

    #[test]
    fn quality_sees_inversion_and_stretching() {
        let mesh = block_mesh(2);
        let (r, a) = quality_after_move(&mesh, &mesh.coords);
        assert!((r - 1.0).abs() < 1e-12);
        // The thin middle column's upper cells: 0.8/3 high, 0.1 wide.
        assert!((a - 8.0 / 3.0).abs() < 1e-12, "aspect {a}");
        let mut moved = mesh.coords.clone();
        // Push the node at (0.5, 0.1) through its neighbour above.
        let n = (0..mesh.n_nodes()).find(|&n| mesh.node(n) == [0.5, 0.1]).unwrap();
        moved[n * 2 + 1] = 0.5;
        assert!(quality_after_move(&mesh, &moved).0 < 0.0);
    }

    #[test]
    fn interface_order_walks_the_chain() {
        let mesh = block_mesh(2);
        let tag = mesh.boundary_id("interface").unwrap();
        let order = interface_node_order(&mesh, tag);
        assert_eq!(order.len(), 2 + 2 + 2 + 1);
        for w in order.windows(2) {
            let (a, b) = (mesh.node(w[0]), mesh.node(w[1]));
            let dist = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            assert!(dist < 0.11, "consecutive nodes are neighbours: {a:?} {b:?}");
        }
        assert_eq!(mesh.node(order[0]), [0.4, 0.0]);
    }
}
