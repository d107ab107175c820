//! `[detachment]`: growth cases lose biomass when the fluid load exceeds
//! the biofilm's strength: by threshold erosion on Γ, and by sloughing of
//! whole pieces whose attachment is overstressed.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::{CaseError, GrowthFlow, LoadedCase};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetachmentSection {
    /// Threshold erosion: where the shear stress τ on Γ exceeds this (in
    /// the units of `growth.stress_measure`), the interface retreats by
    /// `erosion_speed` on top of the growth law.
    #[serde(default)]
    pub shear_strength: Option<f64>,
    /// The same for the normal stress in tension (σ > 0).
    #[serde(default)]
    pub normal_strength: Option<f64>,
    /// The extra retreat (m/s) where a strength is exceeded.
    #[serde(default)]
    pub erosion_speed: f64,
    /// Sloughing: a connected piece of biofilm whose mean traction on the
    /// substratum (Pa, from the biofilm's Cauchy stress at the end of the
    /// inner loop) exceeds this is removed whole; so is a piece that no
    /// longer touches the substratum.
    #[serde(default)]
    pub attachment_strength: Option<f64>,
    /// The boundaries the biofilm is attached to (sloughing).
    #[serde(default)]
    pub substratum: Vec<String>,
}

pub(super) fn validate_detachment(lc: &LoadedCase) -> Result<(), CaseError> {
    let Some(d) = &lc.case.detachment else {
        return Ok(());
    };
    let Some(g) = &lc.case.growth else {
        return lc.bad("detachment", "only growth cases detach biomass; remove [detachment]");
    };
    for (key, v) in [
        ("shear_strength", d.shear_strength),
        ("normal_strength", d.normal_strength),
        ("attachment_strength", d.attachment_strength),
    ] {
        if let Some(v) = v {
            if !(v > 0.0 && v.is_finite()) {
                return lc.bad(&format!("detachment.{key}"), "a strength: give a finite value > 0");
            }
        }
    }
    if !(d.erosion_speed >= 0.0 && d.erosion_speed.is_finite()) {
        return lc.bad("detachment.erosion_speed", "a speed in m/s: give a finite value >= 0");
    }
    let erodes = d.erosion_speed > 0.0;
    if erodes != (d.shear_strength.is_some() || d.normal_strength.is_some()) {
        return lc.bad(
            "detachment.erosion_speed",
            "threshold erosion needs both a speed > 0 and shear_strength or normal_strength",
        );
    }
    if d.attachment_strength.is_some() {
        if d.substratum.is_empty() {
            return lc.bad(
                "detachment.substratum",
                "sloughing needs the boundaries the biofilm is attached to, e.g. [\"bottom\"]",
            );
        }
        if g.grow_tag.is_some() {
            return lc.bad(
                "detachment.attachment_strength",
                "sloughing retags the whole interface, not a growing part of it: remove growth.grow_tag or the sloughing",
            );
        }
        if g.flow != GrowthFlow::Fsi || g.rigid {
            return lc.bad(
                "detachment.attachment_strength",
                "sloughing needs the biofilm's stress: growth.flow = \"fsi\" and a deformable biofilm (rigid = false)",
            );
        }
    }
    if !erodes && d.attachment_strength.is_none() {
        return lc.bad(
            "detachment",
            "say how biomass detaches: erosion_speed with a strength, or attachment_strength",
        );
    }
    Ok(())
}
