//! The three horizons of a chunked policy, held in one validated type: the
//! interplay of observation, prediction and execution horizons is where users of
//! Diffusion Policy trip most, so an inconsistent triple cannot be built.

use serde::{Deserialize, Serialize};

/// `obs` past frames condition a prediction of `pred` actions, of which `exec`
/// are executed before the next plan. The prediction starts at the oldest
/// observed frame, so the first executed action is index `obs − 1` (the current
/// step), and `obs − 1 + exec ≤ pred`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RawHorizons", into = "RawHorizons")]
pub struct Horizons {
    obs: usize,
    pred: usize,
    exec: usize,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HorizonsError {
    #[error("horizons: obs ({obs}), pred ({pred}) and exec ({exec}) must all be at least 1")]
    Zero { obs: usize, pred: usize, exec: usize },
    #[error("horizons: obs − 1 + exec = {} exceeds pred = {pred}: the executed actions would run past the prediction", obs - 1 + exec)]
    ExecPastPred { obs: usize, pred: usize, exec: usize },
}

impl Horizons {
    pub fn new(obs: usize, pred: usize, exec: usize) -> Result<Self, HorizonsError> {
        if obs == 0 || pred == 0 || exec == 0 {
            return Err(HorizonsError::Zero { obs, pred, exec });
        }
        if obs - 1 + exec > pred {
            return Err(HorizonsError::ExecPastPred { obs, pred, exec });
        }
        Ok(Self { obs, pred, exec })
    }

    /// Observed frames per plan (`To`).
    pub fn obs(self) -> usize {
        self.obs
    }

    /// Predicted actions per plan (`Tp`).
    pub fn pred(self) -> usize {
        self.pred
    }

    /// Executed actions per plan (`Ta`).
    pub fn exec(self) -> usize {
        self.exec
    }

    /// Index of the first executed action within a prediction.
    pub fn first_exec(self) -> usize {
        self.obs - 1
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHorizons {
    obs: usize,
    pred: usize,
    exec: usize,
}

impl TryFrom<RawHorizons> for Horizons {
    type Error = HorizonsError;
    fn try_from(r: RawHorizons) -> Result<Self, Self::Error> {
        Horizons::new(r.obs, r.pred, r.exec)
    }
}

impl From<Horizons> for RawHorizons {
    fn from(h: Horizons) -> Self {
        RawHorizons { obs: h.obs, pred: h.pred, exec: h.exec }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inconsistent_horizons_are_rejected() {
        assert!(Horizons::new(2, 16, 8).is_ok());
        assert!(Horizons::new(1, 4, 4).is_ok());
        assert_eq!(Horizons::new(2, 16, 16), Err(HorizonsError::ExecPastPred { obs: 2, pred: 16, exec: 16 }));
        assert!(matches!(Horizons::new(0, 16, 8), Err(HorizonsError::Zero { .. })));
        assert!(matches!(Horizons::new(2, 16, 0), Err(HorizonsError::Zero { .. })));
        let bad: Result<Horizons, _> = serde_json::from_str(r#"{"obs":3,"pred":4,"exec":4}"#);
        assert!(bad.unwrap_err().to_string().contains("exceeds pred"));
        let h: Horizons = serde_json::from_str(r#"{"obs":2,"pred":16,"exec":8}"#).unwrap();
        assert_eq!((h.obs(), h.pred(), h.exec(), h.first_exec()), (2, 16, 8, 1));
    }
}
