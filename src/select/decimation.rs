//! What a decimation (greedy or LumiProbes) records: when to stop, every removal with the error
//! after it, and the importance rank of every candidate, the ground truth a learned model trains on.

use serde::Serialize;

/// When a decimation stops: at `budget` probes (or, without one, at the top `1 − threshold` of the
/// candidates, as the model's threshold counts them), before a removal that would make the error
/// exceed `max_error`, or when no probe can be removed (only hull anchors are left), whichever
/// comes first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Stop {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub budget: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_error: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threshold: Option<f64>,
}

impl Stop {
    pub fn at_budget(budget: usize) -> Stop {
        Stop { budget: Some(budget), ..Stop::default() }
    }

    /// The top `1 − threshold` of the candidates, as the model's threshold keeps them.
    pub fn at_threshold(threshold: f64) -> Stop {
        Stop { threshold: Some(threshold), ..Stop::default() }
    }

    /// This stop for `candidates` probes, with a threshold turned into a budget.
    pub(crate) fn for_candidates(self, candidates: usize) -> Stop {
        let from_threshold = self.threshold.map(|t| super::learned::count_for_threshold(t, candidates));
        Stop { budget: self.budget.or(from_threshold), ..self }
    }

    /// Whether `count` probes are few enough.
    pub(crate) fn reached(&self, count: usize) -> bool {
        self.budget.is_some_and(|b| count <= b)
    }

    /// Whether a removal leading to `error` is one too many.
    pub(crate) fn exceeded_by(&self, error: f64) -> bool {
        self.max_error.is_some_and(|e| error > e)
    }
}

/// One probe removed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Removal {
    /// Index into the decimated positions.
    pub index: usize,
    /// The error of the probes left after this removal.
    pub error: f64,
}

/// The result of a decimation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Decimation {
    /// The error with every candidate kept.
    pub initial_error: f64,
    /// In the order they happened.
    pub removals: Vec<Removal>,
    /// The indices left, ascending.
    pub kept: Vec<usize>,
    /// The error of `kept`.
    pub final_error: f64,
    /// Per candidate, its importance in [0, 1]: its position in the removal order, then the kept
    /// probes by ascending cost of removing them next (hull anchors and probes that cannot be
    /// removed last, by index), divided by the candidate count − 1. The first probe removed has 0.
    pub rank: Vec<f32>,
}

impl Decimation {
    /// From the removals and, for every kept candidate, what removing it next would cost
    /// (`None`: it cannot be removed).
    pub(crate) fn new(initial_error: f64, removals: Vec<Removal>, next_costs: &[Option<f64>], alive: &[bool]) -> Decimation {
        let n = alive.len();
        let mut kept: Vec<usize> = (0..n).filter(|&i| alive[i]).collect();
        let final_error = removals.last().map_or(initial_error, |r| r.error);
        let mut by_cost = kept.clone();
        by_cost.sort_by(|&a, &b| {
            let cost = |i: usize| next_costs[i].unwrap_or(f64::INFINITY);
            cost(a).total_cmp(&cost(b)).then(a.cmp(&b))
        });
        let mut rank = vec![0.0; n];
        let scale = (n.max(2) - 1) as f32;
        for (position, index) in removals.iter().map(|r| r.index).chain(by_cost).enumerate() {
            rank[index] = position as f32 / scale;
        }
        kept.sort_unstable();
        Decimation { initial_error, removals, kept, final_error, rank }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_follow_removals_then_the_cheapest_kept() {
        let removals = vec![Removal { index: 2, error: 0.1 }, Removal { index: 0, error: 0.2 }];
        let d = Decimation::new(0.0, removals, &[None, None, None, Some(5.0), Some(1.0)], &[false, true, false, true, true]);
        assert_eq!(d.kept, [1, 3, 4]);
        assert_eq!(d.final_error, 0.2);
        assert_eq!(d.rank, [0.25, 1.0, 0.0, 0.75, 0.5]);
    }
}
