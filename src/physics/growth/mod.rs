//! The slow time scale: the growth law (19) on the interface and the data
//! of the growth step (20)–(22).
//!
//! The growth law works on a [`Surface`]: Γ and Γ_g with their nodal data,
//! put together on rank 0 from the distributed mesh, by node id of the mesh
//! as built. The mesh-motion solve that follows is distributed: each rank
//! finds the zeros it prescribes on the other boundaries in its own part
//! ([`mesh_motion_zeros`]; see `coupling::multiscale`).

use crate::case::{GrowthSection, ReferencePressure, StressMeasureKind};
use crate::mesh::{cell_faces, corner_jacobian_min, face_key, nodes_per_face, LocalMesh, Mesh, MeshView};
use std::collections::{BTreeMap, HashSet};

pub mod surface;

pub use surface::Surface;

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

/// Tags of the growth step, as boundary ids of the mesh.
#[derive(Debug, Clone)]
pub struct GrowthTags {
    /// The whole interface Γ and the part Γ_g that moves.
    pub interface: u32,
    pub grow: u32,
    pub fixed: Vec<u32>,
    pub slip: Vec<u32>,
}

/// The zeros each rank prescribes in the growth step's mesh motion on the
/// boundaries of its part other than Γ and Γ_g, by mesh id × D +
/// component: every component on the fixed boundaries and on the
/// biofilm's other boundary faces, the normal component on the slip
/// faces. With Γ prescribed ([`Surface::constraints`], which take
/// precedence) the pseudo-elastic problem on the whole mesh splits into
/// the structure solve (20) and the fluid solve (21). A face borders the
/// biofilm when its cell is biofilm or its key is in `across`
/// ([`faces_across_from_biofilm`]).
pub fn mesh_motion_zeros(
    local: &LocalMesh,
    tags: &GrowthTags,
    is_biofilm: &[bool],
    across: &HashSet<[usize; 4]>,
) -> BTreeMap<usize, f64> {
    let d = local.dim;
    let mut out = BTreeMap::new();
    for f in 0..local.n_faces() {
        let (t, face) = (local.face_tag[f], local.face(f));
        let ids: Vec<usize> = face.iter().map(|&l| local.node_original[l]).collect();
        let slip = tags.slip.contains(&t);
        let borders = is_biofilm[local.cell_region[local.face_cell[f]] as usize] || across.contains(&face_key(&ids));
        let biofilm_side = t != tags.interface && t != tags.grow && !slip && borders;
        if tags.fixed.contains(&t) || biofilm_side {
            for &m in &ids {
                (0..d).for_each(|i| _ = out.insert(m * d + i, 0.0));
            }
        }
        if let Some(axis) = slip.then(|| surface::plane_axis(local, face)).flatten() {
            for &m in &ids {
                out.insert(m * d + axis, 0.0);
            }
        }
    }
    out
}

/// Keys (by mesh node) of the tagged faces of `mesh` whose own cell is
/// not biofilm but whose cell across is: the one thing about a face that
/// its rank's part need not show.
pub fn faces_across_from_biofilm(mesh: &Mesh, is_biofilm: &[bool]) -> HashSet<[usize; 4]> {
    let npf = nodes_per_face(mesh.dim);
    let wanted: HashSet<[usize; 4]> = (0..mesh.n_faces())
        .filter(|&f| !is_biofilm[mesh.cell_region[mesh.face_cell[f]] as usize])
        .map(|f| face_key(mesh.face(f)))
        .collect();
    let mut out = HashSet::new();
    for c in (0..mesh.n_cells()).filter(|&c| is_biofilm[mesh.cell_region[c] as usize]) {
        let cell = mesh.cell(c);
        for lf in cell_faces(mesh.dim) {
            let ids: Vec<usize> = lf.iter().map(|&i| cell[i]).collect();
            let key = face_key(&ids[..npf]);
            if wanted.contains(&key) {
                out.insert(key);
            }
        }
    }
    out
}

/// Mesh quality: the smallest ratio over cells of the smallest corner
/// Jacobian after and before a move, and the largest cell aspect ratio
/// (longest over shortest edge) after it.
pub fn quality_after_move(mesh: &MeshView, moved: &[f64]) -> (f64, f64) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};
    use crate::mesh::Mesh;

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

    /// The whole of `mesh` as a one-rank part.
    fn whole(mesh: &Mesh) -> LocalMesh {
        LocalMesh::distribute(mesh, &vec![0; mesh.n_cells()], 0, 1)
    }

    fn tags_of(mesh: &Mesh, slip: &[&str]) -> GrowthTags {
        let id = |t: &str| mesh.boundary_id(t).unwrap();
        GrowthTags {
            interface: id("interface"),
            grow: id("interface"),
            fixed: vec![],
            slip: slip.iter().map(|t| id(t)).collect(),
        }
    }

    fn surface_of(mesh: &Mesh, tags: &GrowthTags) -> Surface {
        Surface::of_local(&whole(mesh), tags, &biofilm_flags(mesh), None)
    }

    /// Nodal data f(x) on the surface's nodes.
    fn data_on(s: &Surface, f: impl Fn(&[f64]) -> [f64; 3]) -> InterfaceData {
        let mut data = InterfaceData::zeros(s.n_nodes());
        for i in 0..s.n_nodes() {
            [data.flux[i], data.normal_stress[i], data.shear_stress[i]] = f(s.node(i));
        }
        data
    }

    #[test]
    fn a_surface_put_together_from_parts_is_the_whole_mesh_surface() {
        use surface::{Answers, Faces, OwnedData};
        let f = |x: &[f64]| [1.0 + x[0], 2.0 * x[1] - x[0], x[0] * x[1]];
        for dim in [2, 3] {
            let mesh = block_mesh(dim);
            let mut tags = tags_of(&mesh, &["bottom"]);
            tags.fixed = vec![mesh.boundary_id("left").unwrap()];
            let flags = biofilm_flags(&mesh);
            let one = surface_of(&mesh, &tags);
            // Cells dealt to three parts in turn: a face's cells, and its
            // nodes' owners, differ from part to part.
            let part: Vec<usize> = (0..mesh.n_cells()).map(|c| (c * 7 / 3) % 3).collect();
            let locals: Vec<LocalMesh> = (0..3).map(|r| LocalMesh::distribute(&mesh, &part, r, 3)).collect();
            let faces = Faces::join(locals.iter().map(|l| Faces::of(l, &tags)).collect());
            let (nodes, keys) = faces.skeleton();
            let owned: Vec<(InterfaceData, InterfaceData, Vec<f64>)> = locals
                .iter()
                .map(|l| {
                    let mut d = InterfaceData::zeros(l.n_owned_nodes);
                    for i in 0..l.n_owned_nodes {
                        [d.flux[i], d.normal_stress[i], d.shear_stress[i]] = f(l.node(i));
                    }
                    let u = (0..l.n_owned_nodes * dim).map(|k| l.coords[k] * 0.5).collect();
                    (d.clone(), d, u)
                })
                .collect();
            let answers = Answers::join(
                locals
                    .iter()
                    .zip(&owned)
                    .map(|(l, (d, last, u))| {
                        let o = OwnedData {
                            data: d,
                            last,
                            displacement: u,
                        };
                        Answers::of(l, &tags, &flags, (&nodes, &keys), Some(&o))
                    })
                    .collect(),
            );
            let parts = Surface::assemble(dim, &faces, &answers, true);
            assert_eq!(
                (&parts.nodes, &parts.coords, &parts.flags),
                (&one.nodes, &one.coords, &one.flags)
            );
            assert!(
                parts.flags.iter().any(|&b| b & surface::FIXED == 0 && b != 0),
                "slip feet seen"
            );
            assert_eq!(parts.data, data_on(&one, f));
            assert_eq!(parts.last, parts.data);
            let half: Vec<f64> = one.coords.iter().map(|x| x * 0.5).collect();
            assert_eq!(parts.displacement, half);
            let grown = |s: &Surface| {
                s.constraints(&s.growth_displacement(&s.speeds(tags.grow, &law(), &s.data, 2), 0.5, &tags))
            };
            let mut whole_data = one.clone();
            whole_data.data = data_on(&one, f);
            let (a, b) = (grown(&parts), grown(&whole_data));
            assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
            assert!(a.iter().all(|(k, v)| (v - b[k]).abs() <= 1e-15 * (1.0 + v.abs())));
            let across = faces_across_from_biofilm(&mesh, &flags);
            let union: BTreeMap<usize, f64> = locals
                .iter()
                .flat_map(|l| mesh_motion_zeros(l, &tags, &flags, &across))
                .collect();
            assert_eq!(union, mesh_motion_zeros(&whole(&mesh), &tags, &flags, &across));
            assert_eq!(
                (&parts.faces, &parts.face_tag, &parts.inside),
                (&one.faces, &one.face_tag, &one.inside)
            );
        }
    }

    #[test]
    fn a_slab_smooths_depth_independent_speeds_as_the_plane_problem() {
        let plane = block_mesh(2);
        let spike = |x: &[f64]| 2.0 + if x[0] == 0.4 && x[1] == 0.2 { -50.0 } else { 3.0 * x[1] };
        let smoothed = |mesh: &Mesh| {
            let tags = tags_of(mesh, &[]);
            let s = surface_of(mesh, &tags);
            let data = data_on(&s, |x| [spike(x) / 2.0, 0.0, 0.0]);
            let v = s.speeds(tags.grow, &law(), &data, 3);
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
            let tags = tags_of(&mesh, &[]);
            let s = surface_of(&mesh, &tags);
            let normals = s.biofilm_normals(tags.grow);
            assert_eq!(normals.len(), s.n_nodes());
            for (i, v) in &normals {
                let x = s.node(*i);
                assert_eq!(x, mesh.node(s.nodes[*i]));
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
        let tags = tags_of(&mesh, &["bottom"]);
        let s = surface_of(&mesh, &tags);
        let data = data_on(&s, |_| [1.0, 0.0, 0.0]);
        let v = s.speeds(tags.grow, &law(), &data, 0);
        let g = s.growth_displacement(&v, 0.5, &tags);
        assert_eq!(g.len(), s.n_nodes());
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
        let c = s.constraints(&g);
        // Every interface node is prescribed in both components, to d̃.
        for (n, d) in &g {
            assert_eq!((c[&(n * 2)], c[&(n * 2 + 1)]), (d[0], d[1]));
        }
        let across = faces_across_from_biofilm(&mesh, &biofilm_flags(&mesh));
        let mut zeros = mesh_motion_zeros(&whole(&mesh), &tags, &biofilm_flags(&mesh), &across);
        zeros.retain(|k, _| !c.contains_key(k));
        assert!(zeros.values().all(|&z| z == 0.0));
        let c: BTreeMap<usize, f64> = c.into_iter().chain(zeros).collect();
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
        let tags = tags_of(&mesh, &[]);
        let s = surface_of(&mesh, &tags);
        let tag = tags.grow;
        let mut data = data_on(&s, |_| [1.0, 0.0, 0.0]);
        let uniform = s.speeds(tag, &law(), &data, 3);
        assert!(uniform.values().all(|v| (v - 2.0).abs() < 1e-14));
        // A shear spike at the corner (0.4, 0.2).
        let at = (0..s.n_nodes()).find(|&i| s.node(i) == [0.4, 0.2]).unwrap();
        let corner = s.nodes[at];
        data.shear_stress[at] = 100.0;
        let raw = s.speeds(tag, &law(), &data, 0);
        let smooth = s.speeds(tag, &law(), &data, 2);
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
        let (r, a) = quality_after_move(&mesh.view(), &mesh.coords);
        assert!((r - 1.0).abs() < 1e-12);
        // The thin middle column's upper cells: 0.8/3 high, 0.1 wide.
        assert!((a - 8.0 / 3.0).abs() < 1e-12, "aspect {a}");
        let mut moved = mesh.coords.clone();
        // Push the node at (0.5, 0.1) through its neighbour above.
        let n = (0..mesh.n_nodes()).find(|&n| mesh.node(n) == [0.5, 0.1]).unwrap();
        moved[n * 2 + 1] = 0.5;
        assert!(quality_after_move(&mesh.view(), &moved).0 < 0.0);
    }

    #[test]
    fn interface_order_walks_the_chain() {
        let mesh = block_mesh(2);
        let tags = tags_of(&mesh, &[]);
        let order = surface_of(&mesh, &tags).node_order(tags.interface);
        assert_eq!(order.len(), 2 + 2 + 2 + 1);
        for w in order.windows(2) {
            let (a, b) = (mesh.node(w[0]), mesh.node(w[1]));
            let dist = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            assert!(dist < 0.11, "consecutive nodes are neighbours: {a:?} {b:?}");
        }
        assert_eq!(mesh.node(order[0]), [0.4, 0.0]);
    }
}
