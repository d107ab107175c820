//! The interface as the growth law sees it: the faces of Γ and Γ_g with
//! the nodal data at their nodes, held by rank 0. It is put together from
//! what each rank holds of the distributed mesh in two rounds (see
//! `coupling::multiscale`): the faces, then, for the nodes and faces rank
//! 0 names, the biofilm cell each face borders, the boundary conditions
//! of each node and the nodal values. Every piece is O(|Γ|).
//!
//! Nodes are named by their index in the mesh as built (the id that stays
//! the same whatever the partition), so a surface built on any number of
//! ranks is the same surface.

use super::{face_area_vector, GrowthLaw, GrowthTags, InterfaceData};
use crate::mesh::{cell_faces, face_key, nodes_per_face, LocalMesh};
use std::collections::{BTreeMap, HashMap};

/// Bit of [`Answers::flags`]: the node lies on a fixed boundary.
pub const FIXED: u8 = 1;

/// Bit of [`Answers::flags`]: the node lies on a slip face normal to `axis`.
pub fn slip_bit(axis: usize) -> u8 {
    2 << axis
}

/// The faces of Γ and Γ_g a rank holds (first round): nodes by mesh id.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faces {
    pub nodes: Vec<usize>,
    pub tag: Vec<u32>,
}

impl Faces {
    /// The faces of `local` tagged Γ or Γ_g.
    pub fn of(local: &LocalMesh, tags: &GrowthTags) -> Faces {
        let mut out = Faces::default();
        for f in (0..local.n_faces()).filter(|&f| [tags.interface, tags.grow].contains(&local.face_tag[f])) {
            out.nodes.extend(local.face(f).iter().map(|&n| local.node_original[n]));
            out.tag.push(local.face_tag[f]);
        }
        out
    }

    /// All ranks' faces, in an order that does not depend on the
    /// partition (by their sorted node ids, then tag), so that sums over
    /// faces add in the same order on any number of ranks.
    pub fn join(parts: Vec<Faces>) -> Faces {
        let mut all = Faces::default();
        for p in parts {
            all.nodes.extend(p.nodes);
            all.tag.extend(p.tag);
        }
        let npf = all.nodes.len().checked_div(all.tag.len()).unwrap_or(1).max(1);
        let mut order: Vec<usize> = (0..all.tag.len()).collect();
        let face = |f: usize| &all.nodes[f * npf..(f + 1) * npf];
        order.sort_by_key(|&f| (face_key(face(f)), all.tag[f], face(f).to_vec()));
        Faces {
            nodes: order.iter().flat_map(|&f| face(f).to_vec()).collect(),
            tag: order.iter().map(|&f| all.tag[f]).collect(),
        }
    }

    /// The surface's nodes (mesh ids, ascending) and the key of each face:
    /// what rank 0 asks the other ranks about.
    pub fn skeleton(&self) -> (Vec<usize>, Vec<[usize; 4]>) {
        let mut nodes = self.nodes.clone();
        nodes.sort_unstable();
        nodes.dedup();
        let npf = if self.tag.is_empty() {
            1
        } else {
            self.nodes.len() / self.tag.len()
        };
        let keys = self.nodes.chunks(npf.max(1)).map(face_key).collect();
        (nodes, keys)
    }
}

/// What a rank knows about the nodes and faces rank 0 asked about (second
/// round).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Answers {
    /// Biofilm cells that contain a face: the face (index in the keys),
    /// the cell's mesh id and its centroid (`dim` each).
    pub cell_face: Vec<usize>,
    pub cell: Vec<usize>,
    pub centroid: Vec<f64>,
    /// Boundary conditions met at a node: mesh id and [`FIXED`] / [`slip_bit`].
    pub flag_node: Vec<usize>,
    pub flags: Vec<u32>,
    /// Owned nodes of the surface: mesh id, then per node its coordinates
    /// and, when the data were asked for, J, σ, τ driving growth, the last
    /// step's J, σ, τ and the structure's displacement.
    pub node: Vec<usize>,
    pub values: Vec<f64>,
}

/// The nodal data on the owned nodes of a rank (by local node).
pub struct OwnedData<'a> {
    pub data: &'a InterfaceData,
    pub last: &'a InterfaceData,
    pub displacement: &'a [f64],
}

/// Values per node in [`Answers::values`].
fn stride(dim: usize, with_data: bool) -> usize {
    if with_data {
        dim + 6 + dim
    } else {
        dim
    }
}

impl Answers {
    /// This rank's answers about the surface nodes `nodes` (mesh ids,
    /// ascending) and the faces `keys`.
    pub fn of(
        local: &LocalMesh,
        tags: &GrowthTags,
        is_biofilm: &[bool],
        (nodes, keys): (&[usize], &[[usize; 4]]),
        owned: Option<&OwnedData>,
    ) -> Answers {
        let mut a = Answers::default();
        a.biofilm_cells(local, is_biofilm, keys);
        a.boundary_flags(local, tags, nodes);
        let on_surface = |l: usize| nodes.binary_search(&local.node_original[l]).is_ok();
        let d = local.dim;
        for l in (0..local.n_owned_nodes).filter(|&l| on_surface(l)) {
            a.node.push(local.node_original[l]);
            a.values.extend_from_slice(local.node(l));
            if let Some(o) = owned {
                for v in [o.data, o.last] {
                    a.values.extend([v.flux[l], v.normal_stress[l], v.shear_stress[l]]);
                }
                a.values.extend_from_slice(&o.displacement[l * d..(l + 1) * d]);
            }
        }
        a
    }

    fn biofilm_cells(&mut self, local: &LocalMesh, is_biofilm: &[bool], keys: &[[usize; 4]]) {
        // A face listed more than once is answered for each listing.
        let mut at: HashMap<[usize; 4], Vec<usize>> = HashMap::new();
        keys.iter()
            .enumerate()
            .for_each(|(k, &key)| at.entry(key).or_default().push(k));
        let npf = nodes_per_face(local.dim);
        for c in (0..local.n_cells()).filter(|&c| is_biofilm[local.cell_region[c] as usize]) {
            let cell = local.cell(c);
            for lf in cell_faces(local.dim) {
                let ids: Vec<usize> = lf.iter().map(|&i| local.node_original[cell[i]]).collect();
                for &k in at.get(&face_key(&ids[..npf])).map_or(&[][..], |v| &v[..]) {
                    self.cell_face.push(k);
                    self.cell.push(local.cell_original[c]);
                    self.centroid.extend(centroid(local, cell));
                }
            }
        }
    }

    fn boundary_flags(&mut self, local: &LocalMesh, tags: &GrowthTags, nodes: &[usize]) {
        for f in 0..local.n_faces() {
            let t = local.face_tag[f];
            let mut flag = 0u8;
            if tags.fixed.contains(&t) {
                flag |= FIXED;
            }
            if tags.slip.contains(&t) {
                flag |= plane_axis(local, local.face(f)).map_or(0, slip_bit);
            }
            if flag == 0 {
                continue;
            }
            for &l in local.face(f) {
                let m = local.node_original[l];
                if nodes.binary_search(&m).is_ok() {
                    self.flag_node.push(m);
                    self.flags.push(u32::from(flag));
                }
            }
        }
    }

    /// All ranks' answers, in rank order.
    pub fn join(parts: Vec<Answers>) -> Answers {
        let mut out = Answers::default();
        for p in parts {
            out.cell_face.extend(p.cell_face);
            out.cell.extend(p.cell);
            out.centroid.extend(p.centroid);
            out.flag_node.extend(p.flag_node);
            out.flags.extend(p.flags);
            out.node.extend(p.node);
            out.values.extend(p.values);
        }
        out
    }
}

fn centroid(local: &LocalMesh, cell: &[usize]) -> Vec<f64> {
    (0..local.dim)
        .map(|i| cell.iter().map(|&n| local.node(n)[i]).sum::<f64>() / cell.len() as f64)
        .collect()
}

/// The coordinate axis a face is normal to (all its nodes share that
/// coordinate), if any.
pub fn plane_axis(local: &LocalMesh, face: &[usize]) -> Option<usize> {
    let x0 = local.node(face[0]);
    (0..local.dim).find(|&i| {
        face.iter()
            .all(|&n| (local.node(n)[i] - x0[i]).abs() <= 1e-10 * (1.0 + x0[i].abs()))
    })
}

/// Γ and Γ_g with their data, on rank 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub dim: usize,
    /// Mesh id of each surface node, ascending.
    pub nodes: Vec<usize>,
    /// Coordinates by surface node (`dim` each).
    pub coords: Vec<f64>,
    /// Faces of Γ and Γ_g by surface node, 2^(dim-1) each.
    pub faces: Vec<usize>,
    pub face_tag: Vec<u32>,
    /// The centroid of the biofilm cell each face borders (the one first
    /// in the mesh as built when both are), none when it borders none.
    pub inside: Vec<Option<Vec<f64>>>,
    /// [`FIXED`] and [`slip_bit`]s by surface node.
    pub flags: Vec<u8>,
    /// J, σ, τ that drive growth and the last inner step's, and the
    /// structure's displacement (`dim` each), by surface node; all zero
    /// when the data were not gathered.
    pub data: InterfaceData,
    pub last: InterfaceData,
    pub displacement: Vec<f64>,
}

impl Surface {
    /// The surface from the faces of the first round and the answers of
    /// the second.
    pub fn assemble(dim: usize, faces: &Faces, answers: &Answers, with_data: bool) -> Surface {
        let (nodes, keys) = faces.skeleton();
        let n = nodes.len();
        let index = |m: usize| nodes.binary_search(&m).expect("a surface node");
        let mut s = Surface {
            dim,
            faces: faces.nodes.iter().map(|&m| index(m)).collect(),
            face_tag: faces.tag.clone(),
            inside: vec![None; keys.len()],
            flags: vec![0; n],
            coords: vec![0.0; n * dim],
            data: InterfaceData::zeros(n),
            last: InterfaceData::zeros(n),
            displacement: vec![0.0; n * dim],
            nodes: Vec::new(),
        };
        let mut first_cell = vec![usize::MAX; keys.len()];
        for (k, (&f, &c)) in answers.cell_face.iter().zip(&answers.cell).enumerate() {
            if c < first_cell[f] {
                first_cell[f] = c;
                s.inside[f] = Some(answers.centroid[k * dim..(k + 1) * dim].to_vec());
            }
        }
        for (&m, &flag) in answers.flag_node.iter().zip(&answers.flags) {
            s.flags[index(m)] |= flag as u8;
        }
        let w = stride(dim, with_data);
        for (k, &m) in answers.node.iter().enumerate() {
            let (i, v) = (index(m), &answers.values[k * w..(k + 1) * w]);
            s.coords[i * dim..(i + 1) * dim].copy_from_slice(&v[..dim]);
            if with_data {
                for (j, d) in [&mut s.data, &mut s.last].into_iter().enumerate() {
                    let o = dim + 3 * j;
                    (d.flux[i], d.normal_stress[i], d.shear_stress[i]) = (v[o], v[o + 1], v[o + 2]);
                }
                s.displacement[i * dim..(i + 1) * dim].copy_from_slice(&v[dim + 6..]);
            }
        }
        s.nodes = nodes;
        s
    }

    /// The surface of a mesh held whole by one process (one-rank part).
    pub fn of_local(local: &LocalMesh, tags: &GrowthTags, is_biofilm: &[bool], owned: Option<&OwnedData>) -> Surface {
        let faces = Faces::join(vec![Faces::of(local, tags)]);
        let (nodes, keys) = faces.skeleton();
        let answers = Answers::of(local, tags, is_biofilm, (&nodes, &keys), owned);
        Surface::assemble(local.dim, &faces, &answers, owned.is_some())
    }

    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }

    pub fn n_faces(&self) -> usize {
        self.face_tag.len()
    }

    pub fn face(&self, f: usize) -> &[usize] {
        let npf = nodes_per_face(self.dim);
        &self.faces[f * npf..(f + 1) * npf]
    }

    /// Coordinates of surface node `s`.
    pub fn node(&self, s: usize) -> &[f64] {
        &self.coords[s * self.dim..(s + 1) * self.dim]
    }

    /// The surface index of mesh node `m`.
    pub fn index_of(&self, m: usize) -> Option<usize> {
        self.nodes.binary_search(&m).ok()
    }

    fn faces_tagged(&self, tag: u32) -> impl Iterator<Item = usize> + '_ {
        (0..self.n_faces()).filter(move |&f| self.face_tag[f] == tag)
    }

    /// Growth speeds at the nodes of Γ_g (faces tagged `tag`), by mesh id,
    /// from `data` (by surface node), smoothed by `passes` sweeps of v_a ←
    /// v_a + w_a Σ_b (v_b − v_a) over the nodes b joined to a by a face
    /// edge of Γ_g, with w_a = ¼ (1/k for a node with k > 4 neighbours, so
    /// that each sweep stays a convex combination). In 2D that is v_a ← ½
    /// v_a + ½ mean of its two neighbours (¾ v_a + ¼ v_b at an end of
    /// Γ_g); in 3D the edge weight is the same, so data that do not vary
    /// through a slab's depth are smoothed exactly as in the plane
    /// problem, however many layers the slab has. A node of a 3D surface
    /// with four neighbours keeps none of its own value, so a sweep does
    /// not damp a checkerboard of values (it flips it). The nodal stresses
    /// of a convex corner are singular (the corner node's force over its
    /// lumped area grows as the mesh is refined); a few sweeps spread that
    /// over the neighbouring nodes so the mesh can follow.
    pub fn speeds(&self, tag: u32, law: &GrowthLaw, data: &InterfaceData, passes: usize) -> BTreeMap<usize, f64> {
        let mut neighbours: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for f in self.faces_tagged(tag) {
            let nodes = self.face(f);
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
            .map(|&s| (s, law.speed(data.flux[s], data.normal_stress[s], data.shear_stress[s])))
            .collect();
        for _ in 0..passes {
            v = neighbours
                .iter()
                .map(|(&s, nb)| {
                    let w = if nb.len() > 4 { 1.0 / nb.len() as f64 } else { 0.25 };
                    let own = 1.0 - w * nb.len() as f64;
                    (s, own * v[&s] + w * nb.iter().map(|m| v[m]).sum::<f64>())
                })
                .collect();
        }
        v.into_iter().map(|(s, x)| (self.nodes[s], x)).collect()
    }

    /// Area-weighted unit normals, pointing out of the biofilm, at the
    /// nodes of the faces tagged `tag` that border a biofilm cell; by
    /// surface node.
    pub fn biofilm_normals(&self, tag: u32) -> BTreeMap<usize, Vec<f64>> {
        let d = self.dim;
        let mut acc: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
        for f in self.faces_tagged(tag) {
            let Some(inside) = &self.inside[f] else { continue };
            let nodes = self.face(f);
            let x: Vec<&[f64]> = nodes.iter().map(|&s| self.node(s)).collect();
            let n = face_area_vector(d, &x, inside);
            for &s in nodes {
                let a = acc.entry(s).or_insert_with(|| vec![0.0; d]);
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

    /// The growth displacement d̃ = Δt_bio v_g n at the nodes of Γ_g (by
    /// mesh id, D components), with v_g the nodal `speeds`. Nodes on a
    /// slip boundary keep only their tangential part (they slide along
    /// it), nodes on a fixed boundary do not move.
    pub fn growth_displacement(
        &self,
        speeds: &BTreeMap<usize, f64>,
        dt_bio: f64,
        tags: &GrowthTags,
    ) -> BTreeMap<usize, Vec<f64>> {
        self.biofilm_normals(tags.grow)
            .into_iter()
            .map(|(s, normal)| {
                let v = speeds[&self.nodes[s]];
                let mut d: Vec<f64> = normal.iter().map(|c| dt_bio * v * c).collect();
                if self.flags[s] & FIXED != 0 {
                    d.iter_mut().for_each(|x| *x = 0.0);
                }
                for (axis, x) in d.iter_mut().enumerate() {
                    if self.flags[s] & slip_bit(axis) != 0 {
                        *x = 0.0;
                    }
                }
                (self.nodes[s], d)
            })
            .collect()
    }

    /// The prescribed displacement of every node of Γ and Γ_g in the
    /// growth step's mesh motion, by mesh id × D + component: d̃ on Γ_g,
    /// zero on the rest of Γ. (The zeros on the other boundaries each rank
    /// finds in its own part: [`super::mesh_motion_zeros`].)
    pub fn constraints(&self, growth: &BTreeMap<usize, Vec<f64>>) -> BTreeMap<usize, f64> {
        let d = self.dim;
        let mut out = BTreeMap::new();
        for &m in &self.nodes {
            for i in 0..d {
                out.insert(m * d + i, growth.get(&m).map_or(0.0, |g| g[i]));
            }
        }
        out
    }

    /// The nodes of the faces tagged `tag` in order along the interface
    /// (mesh ids): in 2D the chain of its segments (from the end with the
    /// smallest x); in 3D sorted by coordinates.
    pub fn node_order(&self, tag: u32) -> Vec<usize> {
        let faces: Vec<usize> = self.faces_tagged(tag).collect();
        let mut nodes: Vec<usize> = faces.iter().flat_map(|&f| self.face(f).to_vec()).collect();
        nodes.sort_unstable();
        nodes.dedup();
        let by_x = |a: &usize, b: &usize| {
            let (pa, pb) = (self.node(*a), self.node(*b));
            pa.partial_cmp(pb).unwrap_or(std::cmp::Ordering::Equal)
        };
        if self.dim != 2 {
            nodes.sort_by(by_x);
            return nodes.into_iter().map(|s| self.nodes[s]).collect();
        }
        let mut next: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for &f in &faces {
            let s = self.face(f);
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
        order.into_iter().map(|s| self.nodes[s]).collect()
    }
}
