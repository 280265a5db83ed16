//! The table's vocabulary: a row, its p50 / p99 / max, and its ratios to the
//! rows it is compared with (measured in the same run).

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// p50 / p99 / max of one figure (in the row's unit), over `n` samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub n: usize,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Stats {
    /// `None` for no samples (or any non-finite one).
    pub fn of(mut v: Vec<f64>) -> Option<Stats> {
        if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Some(Stats {
            n: v.len(),
            p50: at(0.5),
            p99: at(0.99),
            max: v[v.len() - 1],
        })
    }

    /// One value (a count, a share over a whole run).
    pub fn single(x: f64) -> Option<Stats> {
        Stats::of(vec![x])
    }
}

/// This row's figure over another's: `this / against` at p50, p99 and max,
/// so < 1 means this row costs less (0.02: 50× faster).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ratio {
    pub against: String,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// One line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Stable id, e.g. `horizon.free.warm`, `horizon.free.warm.clarabel_py`.
    pub id: String,
    pub group: &'static str,
    /// What was measured, for people.
    pub what: String,
    pub unit: &'static str,
    pub stats: Option<Stats>,
    /// Why there are no numbers (exactly one of `stats` and `skipped` is set).
    pub skipped: Option<String>,
    pub ratios: Vec<Ratio>,
    /// Ids of the rows to compare with (ratios are filled in at the end).
    #[serde(skip)]
    pub compare: Vec<String>,
    /// Anything else worth keeping (methods used, bytes, allocations…).
    #[serde(skip_serializing_if = "Value::is_null")]
    pub extra: Value,
}

impl Row {
    pub fn new(id: impl Into<String>, group: &'static str, what: impl Into<String>) -> Row {
        Row {
            id: id.into(),
            group,
            what: what.into(),
            unit: "us",
            stats: None,
            skipped: None,
            ratios: Vec::new(),
            compare: Vec::new(),
            extra: Value::Null,
        }
    }

    pub fn unit(mut self, u: &'static str) -> Row {
        self.unit = u;
        self
    }

    /// Samples, or the reason there are none.
    pub fn samples(mut self, v: Vec<f64>) -> Row {
        self.stats = Stats::of(v);
        if self.stats.is_none() {
            self.skipped = Some("no finite samples".into());
        }
        self
    }

    pub fn stats(mut self, s: Option<Stats>, why_none: &str) -> Row {
        self.stats = s;
        if s.is_none() {
            self.skipped = Some(why_none.into());
        }
        self
    }

    pub fn skip(mut self, why: impl Into<String>) -> Row {
        self.stats = None;
        self.skipped = Some(why.into());
        self
    }

    pub fn vs(mut self, id: impl Into<String>) -> Row {
        self.compare.push(id.into());
        self
    }

    pub fn extra(mut self, v: Value) -> Row {
        self.extra = v;
        self
    }
}

/// Fills in every row's ratios from the rows it names; a comparison with a
/// skipped row is left out (the skipped row says why), and so is one where
/// either figure is 0 (below its resolution: a peer idle between two 10 ms
/// CPU clock ticks, like the 5 Hz planner's).
pub fn fill_ratios(rows: &mut [Row]) {
    let found: Vec<(String, Stats)> = rows
        .iter()
        .filter_map(|r| r.stats.map(|s| (r.id.clone(), s)))
        .collect();
    for r in rows.iter_mut() {
        let Some(me) = r.stats else { continue };
        r.ratios = r
            .compare
            .iter()
            .filter_map(|id| {
                let (_, o) = found.iter().find(|(i, _)| i == id)?;
                let ratio = Ratio {
                    against: id.clone(),
                    p50: me.p50 / o.p50,
                    p99: me.p99 / o.p99,
                    max: me.max / o.max,
                };
                [ratio.p50, ratio.p99, ratio.max]
                    .iter()
                    .all(|x| x.is_finite() && *x > 0.0)
                    .then_some(ratio)
            })
            .collect();
    }
}

/// Times `f` call by call, µs each.
pub fn time_each(n: usize, mut f: impl FnMut(usize)) -> Vec<f64> {
    let mut v = Vec::with_capacity(n);
    for i in 0..n {
        let t = std::time::Instant::now();
        f(i);
        v.push(t.elapsed().as_secs_f64() * 1e6);
    }
    v
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_ratios() {
        let s = Stats::of((1..=100).map(f64::from).collect()).unwrap();
        assert_eq!((s.n, s.p50, s.p99, s.max), (100, 51.0, 99.0, 100.0));
        assert!(Stats::of(vec![]).is_none());
        assert!(Stats::of(vec![1.0, f64::NAN]).is_none());
        let mut rows = vec![
            Row::new("a", "g", "a")
                .samples(vec![1.0, 2.0])
                .vs("b")
                .vs("c"),
            Row::new("b", "g", "b").samples(vec![4.0, 8.0]),
            Row::new("c", "g", "c").skip("not here"),
            // A figure below its resolution (0) has no ratio either way.
            Row::new("z", "g", "z").samples(vec![0.0, 0.0]).vs("b"),
            Row::new("w", "g", "w").samples(vec![1.0, 1.0]).vs("z"),
        ];
        fill_ratios(&mut rows);
        assert_eq!(rows[0].ratios.len(), 1);
        assert_eq!(rows[0].ratios[0].against, "b");
        assert_eq!(rows[0].ratios[0].max, 0.25);
        assert!(rows[3].ratios.is_empty() && rows[4].ratios.is_empty());
    }
}
