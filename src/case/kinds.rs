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
    /// The linear solver preset of the FSI system (`fsi.solver`).
    FsiSolver, "fsi.solver" {
        /// MUMPS LU.
        Lu = "lu",
        /// FGMRES with block Gauss–Seidel and AMG blocks.
        Fieldsplit = "fieldsplit",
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_explained() {
        for &n in FsiSolver::NAMES {
            assert_eq!(FsiSolver::try_from(n.to_owned()).unwrap().name(), n);
        }
        let e = AleModel::try_from("neohooke".to_owned()).unwrap_err();
        assert!(e.contains("ale.model") && e.contains("\"neo-hooke\""), "{e}");
    }
}
