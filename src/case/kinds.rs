//! The configuration values that a case file names by a string, as enums.
//! The solvers match on these; the names live here only. An unknown name
//! is rejected when the file is read, with the key and the names allowed.

use crate::error::clip;
use serde::{Deserialize, Serialize};

/// An enum read from (and written as) one of its names.
macro_rules! named {
    ($(#[$doc:meta])* $name:ident, $key:literal { $($(#[$vdoc:meta])* $variant:ident = $text:literal),+ $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub enum $name {
            $($(#[$vdoc])* $variant),+
        }

        impl $name {
            /// The names a case file uses.
            pub const NAMES: &'static [&'static str] = &[$($text),+];

            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $text),+
                }
            }
        }

        impl TryFrom<String> for $name {
            type Error = String;
            fn try_from(s: String) -> Result<Self, String> {
                match s.as_str() {
                    $($text => Ok(Self::$variant),)+
                    _ => Err(unknown($key, &s, Self::NAMES)),
                }
            }
        }

        impl From<$name> for String {
            fn from(v: $name) -> String {
                v.name().to_owned()
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

fn unknown(key: &str, got: &str, names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
    let choices = match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    };
    format!("{key}: `{}` is not known; use {choices}", clip(got, 40))
}

named!(
    /// What a case solves (`problem.kind`).
    ProblemKind, "problem.kind" {
        /// Scalar diffusion–reaction, field `u`.
        Diffusion = "diffusion",
        /// Substrate transport, field `phi`.
        Transport = "transport",
        Solid = "solid",
        Fluid = "fluid",
        /// Prescribed or pseudo-elastic mesh motion.
        Mesh = "mesh",
        Fsi = "fsi",
        /// The slow time scale: growth of the interface.
        Growth = "growth",
    }
);

named!(
    /// Where the mesh comes from (`mesh.kind`).
    MeshKind, "mesh.kind" {
        /// Built-in block-structured.
        Box = "box",
        /// A Gmsh MSH 4.1 file.
        Gmsh = "gmsh",
    }
);

named!(
    /// How the cells are divided among the ranks (`mesh.partitioner`).
    Partitioner, "mesh.partitioner" {
        /// METIS on rank 0, which reads the mesh and sends each rank its part.
        Metis = "metis",
        /// PT-Scotch in parallel (through PETSc) on slices of the mesh;
        /// each rank's part is then built from the slices.
        Ptscotch = "ptscotch",
    }
);

named!(
    /// The linear solver preset of the FSI system (`fsi.solver`).
    FsiSolver, "fsi.solver" {
        /// MUMPS LU.
        Lu = "lu",
        /// FGMRES with block Gauss–Seidel and AMG blocks.
        Fieldsplit = "fieldsplit",
    }
);

named!(
    /// What the FSI Newton tolerance of a time step is relative to
    /// (`fsi.newton_reference`).
    NewtonReference, "fsi.newton_reference" {
        /// |R| at the old level with the new boundary values: the same for
        /// any predictor, so a better one saves iterations.
        StepStart = "step-start",
        /// |R| at the predicted first iterate (SNES's own rtol).
        FirstIterate = "first-iterate",
    }
);

named!(
    /// The FSI fluid mesh model (`ale.model`).
    AleModel, "ale.model" {
        Linear = "linear",
        /// A nonlinear pseudo-solid that resists collapsing cells.
        NeoHooke = "neo-hooke",
    }
);

named!(
    /// The viscous term of the momentum equation (`fluid.viscous_form`).
    ViscousForm, "fluid.viscous_form" {
        /// 2μ ε(u):ε(w): traction-free outflow, the form FSI needs.
        Stress = "stress",
        /// μ ∇u:∇w: the do-nothing outflow of the DFG benchmarks.
        Laplacian = "laplacian",
    }
);

named!(
    /// A structure's constitutive law (`materials.<name>.law`).
    SolidLaw, "materials.<name>.law" {
        StVenantKirchhoff = "svk",
        NeoHooke = "neo-hooke",
    }
);

named!(
    /// Substrate kinetics of a material (`materials.<name>.kinetics`).
    KineticsKind, "materials.<name>.kinetics" {
        None = "none",
        Zero = "zero",
        First = "first",
        Monod = "monod",
    }
);

named!(
    /// The transport form of a material (`materials.<name>.form`).
    TransportForm, "materials.<name>.form" {
        /// Fluid: ∂Φ/∂t|χ + (u − u_G)·∇Φ.
        Convective = "convective",
        /// Biofilm: dΦ/dt + Φ ∇·u_S (the mesh moves with the material).
        Conservative = "conservative",
    }
);

named!(
    /// A boundary condition's type (`boundary[i].type`).
    BoundaryKind, "boundary[].type" {
        Dirichlet = "dirichlet",
        Neumann = "neumann",
        Robin = "robin",
        Slip = "slip",
    }
);

named!(
    /// The field a growth case's boundary condition is for (`boundary[i].field`).
    BoundaryField, "boundary[].field" {
        Flow = "flow",
        Concentration = "concentration",
    }
);

named!(
    /// The comparison with exact kinetics (`verification.kinetics`).
    KineticsCheck, "verification.kinetics" {
        /// dΦ/dt = −R(Φ) at every step.
        Batch = "batch",
        /// Steady u dΦ/dx = −R(Φ) at every node.
        Column = "column",
    }
);

named!(
    /// The flow of a growth case (`growth.flow`).
    GrowthFlow, "growth.flow" {
        /// Diffusion–reaction only (σ = τ = 0).
        None = "none",
        /// The monolithic FSI step before each transport step.
        Fsi = "fsi",
    }
);

named!(
    /// Which J, σ, τ drive growth (`growth.average`).
    GrowthAverage, "growth.average" {
        /// The last inner step.
        Last = "last",
        /// The mean over the inner loop.
        Mean = "mean",
        /// The mean over the last `fsi.periods` periods of the interface force.
        Periods = "periods",
    }
);

named!(
    /// Repartitioning after a growth step (`growth.repartition`).
    Repartition, "growth.repartition" {
        /// When the owned-cell imbalance exceeds 10 %.
        Auto = "auto",
        Always = "always",
        Never = "never",
    }
);

named!(
    /// The σ and τ the growth law acts on (`growth.stress_measure`).
    StressMeasureKind, "growth.stress_measure" {
        /// The fluid traction on Γ (Pa).
        Traction = "traction",
        /// The fluid force on each Γ node (N; in 2D times `growth.depth`).
        NodalForce = "nodal-force",
    }
);

/// The pressure level σ is measured from (`growth.reference_pressure`):
/// a number (Pa, on the scale the outflow condition fixes: p = 0 where the
/// traction is zero), `"interface-mean"` (the mean pressure on Γ at each
/// step), or a point `[x, y(, z)]` (the pressure at the nearest fluid node).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "toml::Value", into = "toml::Value")]
pub enum ReferencePressure {
    Level(f64),
    InterfaceMean,
    Point(Vec<f64>),
}

impl Default for ReferencePressure {
    fn default() -> Self {
        ReferencePressure::Level(0.0)
    }
}

const INTERFACE_MEAN: &str = "interface-mean";

impl TryFrom<toml::Value> for ReferencePressure {
    type Error = String;
    fn try_from(v: toml::Value) -> Result<Self, String> {
        let bad = || {
            format!(
                "growth.reference_pressure: use a pressure in Pa (0.0: the outflow level), \"{INTERFACE_MEAN}\" or a point [x, y(, z)]; got `{}`",
                clip(&v.to_string(), 40)
            )
        };
        match &v {
            toml::Value::Float(x) => Ok(ReferencePressure::Level(*x)),
            toml::Value::Integer(i) => Ok(ReferencePressure::Level(*i as f64)),
            toml::Value::String(s) if s.as_str() == INTERFACE_MEAN => Ok(ReferencePressure::InterfaceMean),
            toml::Value::Array(items) if (2..=3).contains(&items.len()) => items
                .iter()
                .map(|x| match x {
                    toml::Value::Float(f) => Some(*f),
                    toml::Value::Integer(i) => Some(*i as f64),
                    _ => None,
                })
                .collect::<Option<Vec<f64>>>()
                .map(ReferencePressure::Point)
                .ok_or_else(bad),
            _ => Err(bad()),
        }
    }
}

impl From<ReferencePressure> for toml::Value {
    fn from(r: ReferencePressure) -> toml::Value {
        match r {
            ReferencePressure::Level(x) => toml::Value::Float(x),
            ReferencePressure::InterfaceMean => toml::Value::String(INTERFACE_MEAN.to_owned()),
            ReferencePressure::Point(p) => toml::Value::Array(p.into_iter().map(toml::Value::Float).collect()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_explained() {
        for &n in NewtonReference::NAMES {
            assert_eq!(NewtonReference::try_from(n.to_owned()).unwrap().name(), n);
        }
        for &n in FsiSolver::NAMES {
            assert_eq!(FsiSolver::try_from(n.to_owned()).unwrap().name(), n);
        }
        let e = AleModel::try_from("neohooke".to_owned()).unwrap_err();
        assert!(e.contains("ale.model") && e.contains("\"neo-hooke\""), "{e}");
    }
}
