//! Which seeds a number comes from. Methods, presets and tasks were revised while
//! looking at evaluations of training seeds 0 and 1; a figure that reports a result
//! must come from seeds no such decision saw. Training seeds 0–99 are for
//! development, 100 and up for reporting. A cell's evaluation episodes (their
//! poses, scenes and sampling noise) derive from its training seed
//! (`tasks::eval_seed`), so report cells are evaluated on episodes of their own too.

use std::ops::Range;

/// The first training seed of [`Protocol::Report`]; every seed below it is development's.
pub const REPORT_FIRST_SEED: u64 = 100;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Protocol {
    /// Seeds 0–99: free to look at while developing.
    Dev,
    /// Seeds from 100: for the figures the README and the tables report.
    Report,
}

impl Protocol {
    pub const ALL: [Protocol; 2] = [Protocol::Dev, Protocol::Report];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Dev => "dev",
            Self::Report => "report",
        }
    }

    /// The protocol a training seed belongs to.
    pub fn of_seed(seed: u64) -> Self {
        if seed < REPORT_FIRST_SEED { Self::Dev } else { Self::Report }
    }

    pub fn first_seed(self) -> u64 {
        match self {
            Self::Dev => 0,
            Self::Report => REPORT_FIRST_SEED,
        }
    }

    /// The training seeds of `count` seeds under this protocol.
    pub fn seeds(self, count: usize) -> Range<u64> {
        self.first_seed()..self.first_seed() + count as u64
    }

    /// `Err` naming the seed when it is not one of this protocol's.
    pub fn check(self, seed: u64) -> Result<(), String> {
        let of = Self::of_seed(seed);
        if of == self {
            return Ok(());
        }
        Err(format!(
            "seed {seed} is a {} seed; {} seeds are {}",
            of.as_str(),
            self.as_str(),
            match self {
                Self::Dev => format!("below {REPORT_FIRST_SEED}"),
                Self::Report => format!("{REPORT_FIRST_SEED} and up"),
            }
        ))
    }

    /// What a table says of its seeds, e.g. `protocol report (training seeds 100, 101)`;
    /// `Err` when they mix protocols, which a table must not average together.
    pub fn describe(seeds: impl IntoIterator<Item = u64>) -> Result<String, String> {
        let seeds: std::collections::BTreeSet<u64> = seeds.into_iter().collect();
        let of: std::collections::BTreeSet<Protocol> = seeds.iter().map(|&s| Self::of_seed(s)).collect();
        let list =
            |p: Protocol| seeds.iter().filter(|&&s| Self::of_seed(s) == p).map(u64::to_string).collect::<Vec<_>>();
        match of.len() {
            0 => Err("no cells".to_owned()),
            1 => {
                let p = *of.first().expect("one");
                Ok(format!("protocol {} (training seeds {})", p.as_str(), list(p).join(", ")))
            }
            _ => Err(format!(
                "cells of both protocols: dev (training seeds {}) and report ({}); \
                 keep them in separate results folders",
                list(Protocol::Dev).join(", "),
                list(Protocol::Report).join(", ")
            )),
        }
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|p| p.as_str() == s).ok_or_else(|| format!("unknown protocol '{s}' (dev or report)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_belong_to_one_protocol() {
        assert_eq!(Protocol::Report.seeds(2), 100..102);
        assert_eq!(Protocol::Dev.seeds(2), 0..2);
        assert!(Protocol::Report.seeds(5).all(|s| Protocol::of_seed(s) == Protocol::Report));
        assert_eq!(Protocol::of_seed(99), Protocol::Dev);
        assert!(Protocol::Dev.check(99).is_ok() && Protocol::Report.check(100).is_ok());
        assert_eq!(Protocol::Report.check(3).unwrap_err(), "seed 3 is a dev seed; report seeds are 100 and up");
        assert_eq!("report".parse(), Ok(Protocol::Report));
        assert!("held-out".parse::<Protocol>().unwrap_err().contains("'held-out'"));
    }

    #[test]
    fn a_table_names_its_protocol_and_refuses_a_mix() {
        assert_eq!(Protocol::describe([101, 100, 100]).unwrap(), "protocol report (training seeds 100, 101)");
        let err = Protocol::describe([0, 100]).unwrap_err();
        assert!(err.contains("dev (training seeds 0)") && err.contains("report (100)"), "{err}");
    }
}
