//! `dtp plan`: one horizon solve. JSON problem on stdin, JSON horizon on stdout.
//!
//! In: `{"x0": [9], "t0": s, "tN": s, "target": [3], "N": 11, "v_max": x|[3],
//! "a_max": x|[3], "j_max": x|[3], "s_max": x|[3] (optional), "Q": [3]
//! (optional, default [0,1,1]), "R": x (optional, default 0.01)}`.
//! Out: `{"feasible", "status", "t": [N+1], "x": [[9]…], "u": [[3]…], "cost",
//! "iterations"}`; when not feasible `x`, `u` are empty and `cost` is null.
//! Exit codes: 0 solved or infeasible (see `feasible`), 2 bad input (one line
//! on stderr naming the field), 1 internal failure.

use std::io::Read;

use dtp_planner::{HorizonProblem, HorizonSolver, Limits, SolveStatus, Weights};
use serde_json::{json, Map, Value};

#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_a: Args) -> i32 {
    let mut input = String::new();
    if let Err(e) = std::io::stdin().read_to_string(&mut input) {
        eprintln!("dtp plan: cannot read stdin: {e}");
        return 2;
    }
    match solve_json(&input) {
        Ok(out) => {
            println!("{out}");
            0
        }
        Err(PlanCmdError::Input(msg)) => {
            eprintln!("dtp plan: {msg}");
            2
        }
        Err(PlanCmdError::Internal(msg)) => {
            eprintln!("dtp plan: {msg}");
            1
        }
    }
}

#[derive(Debug)]
pub enum PlanCmdError {
    Input(String),
    Internal(String),
}

const FIELDS: [&str; 12] = [
    "x0", "t0", "tN", "target", "N", "v_max", "a_max", "j_max", "s_max", "Q", "R", "schema",
];

fn bad(msg: impl Into<String>) -> PlanCmdError {
    PlanCmdError::Input(msg.into())
}

fn number(obj: &Map<String, Value>, key: &str) -> Result<Option<f64>, PlanCmdError> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => {
            let v = n
                .as_f64()
                .ok_or_else(|| bad(format!("field `{key}`: not a number")))?;
            if v.is_finite() {
                Ok(Some(v))
            } else {
                Err(bad(format!("field `{key}`: must be finite")))
            }
        }
        Some(_) => Err(bad(format!("field `{key}`: must be a number"))),
    }
}

fn required_number(obj: &Map<String, Value>, key: &str) -> Result<f64, PlanCmdError> {
    number(obj, key)?.ok_or_else(|| bad(format!("missing field `{key}`")))
}

fn array<const K: usize>(v: &Value, key: &str) -> Result<[f64; K], PlanCmdError> {
    let arr = v
        .as_array()
        .ok_or_else(|| bad(format!("field `{key}`: must be an array of {K} numbers")))?;
    if arr.len() != K {
        return Err(bad(format!(
            "field `{key}`: expected {K} numbers, got {}",
            arr.len()
        )));
    }
    let mut out = [0.0; K];
    for (i, e) in arr.iter().enumerate() {
        let x = e
            .as_f64()
            .ok_or_else(|| bad(format!("field `{key}[{i}]`: must be a number")))?;
        if !x.is_finite() {
            return Err(bad(format!("field `{key}[{i}]`: must be finite")));
        }
        out[i] = x;
    }
    Ok(out)
}

/// A number or a per-axis `[3]`, each > 0.
fn per_axis(obj: &Map<String, Value>, key: &str) -> Result<Option<[f64; 3]>, PlanCmdError> {
    let v = match obj.get(key) {
        None | Some(Value::Null) => return Ok(None),
        Some(Value::Array(_)) => array::<3>(&obj[key], key)?,
        Some(Value::Number(_)) => [required_number(obj, key)?; 3],
        Some(_) => {
            return Err(bad(format!(
                "field `{key}`: must be a number or an array of 3 numbers"
            )))
        }
    };
    if let Some(i) = v.iter().position(|x| *x <= 0.0) {
        return Err(bad(format!(
            "field `{key}`: limits must be > 0 (got {} on axis {i})",
            v[i]
        )));
    }
    Ok(Some(v))
}

/// Solves the problem given as JSON text; returns the JSON answer.
pub fn solve_json(input: &str) -> Result<Value, PlanCmdError> {
    let root: Value = serde_json::from_str(input).map_err(|e| bad(format!("invalid JSON: {e}")))?;
    let obj = root
        .as_object()
        .ok_or_else(|| bad("the problem must be a JSON object"))?;
    if let Some(k) = obj.keys().find(|k| !FIELDS.contains(&k.as_str())) {
        return Err(bad(format!(
            "unknown field `{k}` (expected one of {})",
            FIELDS.join(", ")
        )));
    }
    let x0 = array::<9>(
        obj.get("x0").ok_or_else(|| bad("missing field `x0`"))?,
        "x0",
    )?;
    let target = array::<3>(
        obj.get("target")
            .ok_or_else(|| bad("missing field `target`"))?,
        "target",
    )?;
    let t0 = required_number(obj, "t0")?;
    let t_n = required_number(obj, "tN")?;
    if t_n <= t0 {
        return Err(bad(format!(
            "field `tN`: must be greater than t0 ({t_n} ≤ {t0})"
        )));
    }
    let n = match obj.get("N") {
        None | Some(Value::Null) => 11,
        Some(v) => match v.as_u64() {
            Some(n) if (2..=1000).contains(&n) => n as usize,
            _ => return Err(bad("field `N`: must be an integer between 2 and 1000")),
        },
    };
    let need = |key: &str| -> Result<[f64; 3], PlanCmdError> {
        per_axis(obj, key)?.ok_or_else(|| bad(format!("missing field `{key}`")))
    };
    let limits = Limits {
        v_max: need("v_max")?,
        a_max: need("a_max")?,
        j_max: need("j_max")?,
        s_max: per_axis(obj, "s_max")?,
    };
    let mut weights = Weights::default();
    if let Some(q) = obj.get("Q") {
        let q = array::<3>(q, "Q")?;
        if q.iter().any(|x| *x < 0.0) {
            return Err(bad("field `Q`: weights must be ≥ 0"));
        }
        weights.q_pos = q[0];
        weights.q_vel = q[1];
        weights.q_acc = q[2];
    }
    if let Some(r) = number(obj, "R")? {
        if r <= 0.0 {
            return Err(bad("field `R`: must be > 0"));
        }
        weights.r = r;
    }
    let mut solver = HorizonSolver::new(n, weights, limits).map_err(|e| bad(e.to_string()))?;
    let pb = HorizonProblem {
        x0,
        t0,
        t_n,
        target,
    };
    let report = solver.solve(&pb).map_err(|e| bad(e.to_string()))?;
    let feasible = report.status == SolveStatus::Solved;
    let status =
        serde_json::to_value(report.status).map_err(|e| PlanCmdError::Internal(e.to_string()))?;
    Ok(json!({
        "feasible": feasible,
        "status": status,
        "t": solver.times(),
        "x": if feasible { json!(solver.states()) } else { json!([]) },
        "u": if feasible { json!(solver.inputs()) } else { json!([]) },
        "cost": if feasible { json!(report.cost) } else { Value::Null },
        "iterations": report.iterations,
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const OK: &str = r#"{"x0":[0,0,0,0,0,0,0,0,0],"t0":0,"tN":10,"target":[0.2,-0.2,0.05],
        "v_max":0.2,"a_max":[5,5,5],"j_max":100}"#;

    fn err(input: &str) -> String {
        match solve_json(input) {
            Err(PlanCmdError::Input(m)) => m,
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn solves_the_paper_problem() {
        let out = solve_json(OK).unwrap();
        assert_eq!(out["feasible"], true);
        assert_eq!(out["t"].as_array().unwrap().len(), 12);
        assert_eq!(out["x"].as_array().unwrap().len(), 12);
        assert!((out["x"][11][0].as_f64().unwrap() - 0.2).abs() < 1e-6);
        assert!((out["x"][11][3].as_f64().unwrap() + 0.2).abs() < 1e-6);
        assert!(out["x"][11][1].as_f64().unwrap().abs() < 1e-6);
        assert!(out["cost"].as_f64().unwrap() > 0.0);
    }

    #[test]
    fn infeasible_is_an_answer_not_an_error() {
        let out = solve_json(&OK.replace("\"tN\":10", "\"tN\":0.5")).unwrap();
        assert_eq!(out["feasible"], false);
        assert_eq!(out["status"], "infeasible");
        assert!(out["cost"].is_null());
    }

    #[test]
    fn bad_input_names_the_field() {
        assert!(err(&OK.replace("\"t0\":0,", "")).contains("`t0`"));
        assert!(err(&OK.replace("[0.2,-0.2,0.05]", "[0.2,-0.2]")).contains("`target`"));
        assert!(err(&OK.replace("\"tN\":10", "\"tN\":0")).contains("`tN`"));
        assert!(err(&OK.replace("\"v_max\":0.2", "\"v_max\":-0.2")).contains("`v_max`"));
        assert!(err(&OK.replace("\"j_max\":100", "\"j_max\":\"fast\"")).contains("`j_max`"));
        assert!(err(&OK.replace("\"t0\":0", "\"t0\":NaN")).contains("invalid JSON"));
        assert!(err(&OK.replace("\"t0\":0", "\"t0\":0,\"speed\":1")).contains("`speed`"));
        assert!(err(&OK.replace("\"t0\":0", "\"t0\":0,\"N\":1")).contains("`N`"));
        assert!(err("[1,2]").contains("object"));
        assert!(err("").contains("invalid JSON"));
    }
}
