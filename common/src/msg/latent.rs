use serde::{Deserialize, Serialize};

use crate::codec::{check_finite, check_text, ValidationError};

/// Width of the global embedding `h_t` (paper Sec. IV-D: `h_t` in R^512).
pub const LATENT_DIM: usize = 512;
/// Upper bound on the number of language-defined phases a task may declare.
pub const MAX_PHASES: usize = 16;

/// The shared latent `z_t = [h_t, rho_t, p_t]`: the only thing the two agents have in common.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Latent {
    pub seq: u64,
    /// Coordinator clock at the observation the latent was computed from, nanoseconds.
    pub stamp_ns: u64,
    pub task_id: String,
    /// Content hash of the coordinator checkpoint that produced it, so agents can log which model drove them.
    pub model_hash: String,
    /// Global embedding `h_t`, [`LATENT_DIM`] floats.
    #[serde(with = "crate::codec::f32_bytes")]
    pub h: Vec<f32>,
    /// Phase belief `rho_t`: K probabilities summing to 1.
    pub rho: Vec<f32>,
    /// Task progress `p_t` in [0, 1].
    pub progress: f32,
}

impl Latent {
    /// `z_t` flattened in the paper's order, `512 + K + 1` floats, as the policies consume it.
    pub fn to_vector(&self) -> Vec<f32> {
        let mut z = Vec::with_capacity(self.h.len() + self.rho.len() + 1);
        z.extend_from_slice(&self.h);
        z.extend_from_slice(&self.rho);
        z.push(self.progress);
        z
    }

    pub fn validate(&self) -> Result<(), ValidationError> {
        check_text("task_id", &self.task_id)?;
        check_text("model_hash", &self.model_hash)?;
        if self.h.len() != LATENT_DIM {
            return Err(ValidationError::new("h", format!("has {} values, expected {LATENT_DIM}", self.h.len())));
        }
        check_finite("h", &self.h)?;
        if self.rho.is_empty() || self.rho.len() > MAX_PHASES {
            return Err(ValidationError::new(
                "rho",
                format!("has {} phases, expected 1..={MAX_PHASES}", self.rho.len()),
            ));
        }
        check_finite("rho", &self.rho)?;
        if self.rho.iter().any(|&r| !(0.0..=1.0).contains(&r)) {
            return Err(ValidationError::new("rho", "probability outside [0, 1]"));
        }
        let sum: f32 = self.rho.iter().sum();
        if (sum - 1.0).abs() > 1e-3 {
            return Err(ValidationError::new("rho", format!("sums to {sum}, expected 1")));
        }
        if !(0.0..=1.0).contains(&self.progress) {
            return Err(ValidationError::new("progress", format!("{} outside [0, 1]", self.progress)));
        }
        Ok(())
    }
}
