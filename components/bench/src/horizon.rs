//! Horizon solve rows: every case set of `dtp_planner::cases` (N = 11, three
//! axes), warm (one solver re-planning the set in order, as the MPC does) and
//! cold (a new solver per horizon), and the same QPs for the Python anchors.

use dtp_planner::cases::{self, CaseSet, N};
use dtp_planner::{HorizonSolver, Methods, SolveMethod, SolveStatus, Weights};
use serde_json::{json, Value};

use super::stats::{time_each, Row};

/// Solves per set.
pub struct Sizes {
    pub warm: usize,
    pub cold: usize,
    pub clarabel: usize,
}

fn solver(set: &CaseSet) -> HorizonSolver {
    HorizonSolver::new(N, Weights::default(), set.limits).expect("catalogue limits are valid")
}

/// Rows of one set: dtp warm, cold, and warm with every axis through
/// Clarabel (Rust); the anchors' rows come from [`anchor_rows`].
pub fn rows(set: &CaseSet, z: &Sizes) -> Vec<Row> {
    let np = set.problems.len();
    let mut out = Vec::new();
    for (mode, solves) in [
        ("warm", z.warm),
        ("cold", z.cold),
        ("clarabel_rs", z.clarabel),
    ] {
        let mut s = solver(set);
        if mode == "clarabel_rs" {
            s.set_methods(Methods::only(SolveMethod::Clarabel));
        }
        let mut axes = [0usize; 3];
        let mut unsolved = 0;
        let times = time_each(solves, |k| {
            let pb = &set.problems[k % np];
            let r = if mode == "cold" {
                let mut c = solver(set);
                std::hint::black_box(c.solve(pb))
            } else {
                std::hint::black_box(s.solve(pb))
            };
            match r {
                Ok(r) if r.status == SolveStatus::Solved => {
                    for m in r.axis_methods.iter().flatten() {
                        axes[*m as usize] += 1;
                    }
                }
                _ => unsolved += 1,
            }
        });
        let share = |i: usize| axes[i] as f64 / (3 * solves).max(1) as f64;
        let (id, what) = match mode {
            "warm" => (
                format!("horizon.{}.warm", set.name),
                format!("horizon {}, warm (dtp)", set.name),
            ),
            "cold" => (
                format!("horizon.{}.cold", set.name),
                format!("horizon {}, cold: new solver (dtp)", set.name),
            ),
            _ => (
                format!("horizon.{}.warm.clarabel_rs", set.name),
                format!("horizon {}, warm, Clarabel only (Rust)", set.name),
            ),
        };
        let mut row = Row::new(&id, "horizon", what).samples(times).extra(json!({
            "horizons": np,
            "unsolved": unsolved,
            "axes_equality_kkt": share(0),
            "axes_active_set": share(1),
            "axes_clarabel": share(2),
        }));
        if mode != "clarabel_rs" {
            let anchor = if mode == "warm" { "warm" } else { "cold" };
            row = row
                .vs(format!("horizon.{}.{anchor}.clarabel_py", set.name))
                .vs(format!("horizon.{}.warm.cvxpy", set.name));
        }
        out.push(row);
    }
    out
}

/// The QP sets as the anchors' job wants them: every horizon as the three
/// axis QPs dtp's solver builds for it.
pub fn job(sets: &[CaseSet]) -> anyhow::Result<Value> {
    let mut qs = Vec::new();
    for set in sets {
        let mut s = solver(set);
        let hs = set
            .problems
            .iter()
            .map(|pb| {
                s.export_qps(pb)
                    .map(|a| serde_json::to_value(a).unwrap_or_default())
            })
            .collect::<Result<Vec<_>, _>>()?;
        qs.push(json!({"name": set.name, "horizons": hs}));
    }
    Ok(json!({
        "qp_sets": qs,
        // dtp's own Clarabel settings (`dtp_planner::qp`, not reference accuracy).
        "settings": {"max_iter": 100, "tol": 1e-8, "iterative_refinement_enable": false},
    }))
}

/// Rows of the Python anchors from the script's answer (or the reason there
/// is none).
pub fn anchor_rows(sets: &[CaseSet], answer: Result<&Value, &str>) -> Vec<Row> {
    let mut out = Vec::new();
    for set in sets {
        for (tool, mode, label) in [
            (
                "clarabel",
                "warm",
                "Clarabel Python API, solver built once, update + solve",
            ),
            (
                "clarabel",
                "cold",
                "Clarabel Python API, new solver + solve",
            ),
            (
                "cvxpy",
                "warm",
                "cvxpy (Clarabel), parametrised problem built once",
            ),
        ] {
            let suffix = if tool == "clarabel" {
                "clarabel_py"
            } else {
                "cvxpy"
            };
            let row = Row::new(
                format!("horizon.{}.{mode}.{suffix}", set.name),
                "horizon",
                format!("horizon {}, {label}", set.name),
            );
            out.push(match answer {
                Err(why) => row.skip(why),
                Ok(a) => {
                    let t = &a[tool];
                    if let Some(why) = t["skipped"].as_str() {
                        row.skip(why)
                    } else {
                        let r = &t[set.name];
                        let stats = serde_json::from_value(r[mode].clone()).ok();
                        row.stats(stats, &format!("{tool} answered no {mode} figure"))
                            .extra(json!({
                                "version": t["version"],
                                "unsolved": r["unsolved"],
                            }))
                    }
                }
            });
        }
    }
    out
}

/// The sets to run.
pub fn sets() -> Vec<CaseSet> {
    cases::all()
}
