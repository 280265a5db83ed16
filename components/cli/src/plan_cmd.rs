//! `dtp plan`: horizon solves. JSON problems on stdin, one JSON answer line per
//! problem on stdout.
//!
//! **Input.** One JSON object (compact or pretty-printed over several lines),
//! or JSON Lines: one object per line. Each problem is answered, and stdout
//! flushed, before the next line is read, so another process can drive the
//! planner as a stream (write a line, read the answer). Blank lines are
//! skipped. A problem may span lines; a line that is a complete JSON object on
//! its own and starts in column 0 always starts a new problem (so a truncated
//! line is answered as an error, not glued to the next).
//!
//! Problem: `{"x0": [9], "t0": s, "tN": s | null, "target": [3], "N": 11,
//! "v_max": x|[3], "a_max": x|[3], "j_max": x|[3], "s_max": x|[3] (optional),
//! "Q": [3] (optional, default [0,1,1]), "R": x (optional, default 0.01),
//! "max_duration": s (optional, only with tN null, default 60), "id": any
//! (optional, echoed)}`.
//! - `tN` a number: the fixed-final-time QP at that `t_N`.
//! - `tN` null or absent: the shortest final time whose horizon respects
//!   every limit, also between the samples (see `dtp_planner::tmin`), up to
//!   `t0 + max_duration`.
//!
//! **Answer.** `{"feasible", "status", "tN", "t": [N+1], "x": [[9]…], "u":
//! [[3]…], "cost", "iterations", "method", "solve_us"}` (+ `"id"`); when not
//! feasible `x`, `u` are empty and `cost` is null. `method` is how the
//! answering horizon was solved (`equality_kkt` or `clarabel`), `solve_us`
//! the wall time of the solve alone (the whole search for `tN` null), in µs.
//! With `tN` null also `"duration"`, `"lower_bound"`, `"solves"` (QP solves of
//! the search) and `"between_sample_rejections"`; no feasible time up to the
//! bound, or a start or target outside the limits, is `feasible: false` with
//! `status` `no_feasible_time` / `start_outside_limits` /
//! `target_outside_limits`, a `"reason"`, `"tN": null` and empty `t`.
//!
//! **Bad input** (malformed JSON, missing, unknown or out-of-range field) is
//! answered with `{"error": message, "field": name | null, "line": n}` (+
//! `"id"` if readable) on stdout and the same message as one line on stderr;
//! the stream goes on with the next problem.
//!
//! **Exit codes**, once stdin ends: 0 every problem answered (solved or
//! infeasible); 2 at least one problem was bad input (or stdin held none);
//! 1 an internal failure or stdin/stdout error (wins over 2).

use std::io::{BufRead, Write};
use std::time::Instant;

use dtp_planner::tmin::MinTimeError;
use dtp_planner::{
    HorizonProblem, Limits, MinTimeConfig, MinTimeSolver, SolveMethod, SolveStatus, Weights,
};
use serde_json::{json, Map, Value};

#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_a: Args) -> i32 {
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    serve(stdin.lock(), stdout.lock(), std::io::stderr())
}

#[derive(Debug)]
pub enum PlanCmdError {
    /// Bad input; `field` names the offending field when there is one.
    Input {
        field: Option<String>,
        msg: String,
    },
    Internal(String),
}

impl std::fmt::Display for PlanCmdError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlanCmdError::Input { msg, .. } | PlanCmdError::Internal(msg) => f.write_str(msg),
        }
    }
}

const FIELDS: [&str; 14] = [
    "x0",
    "t0",
    "tN",
    "target",
    "N",
    "v_max",
    "a_max",
    "j_max",
    "s_max",
    "Q",
    "R",
    "max_duration",
    "id",
    "schema",
];

fn bad(msg: impl Into<String>) -> PlanCmdError {
    PlanCmdError::Input {
        field: None,
        msg: msg.into(),
    }
}

/// An error about `key`, written "field `key`: msg".
fn bad_field(key: &str, msg: impl std::fmt::Display) -> PlanCmdError {
    PlanCmdError::Input {
        field: Some(key.to_string()),
        msg: format!("field `{key}`: {msg}"),
    }
}

fn missing(key: &str) -> PlanCmdError {
    PlanCmdError::Input {
        field: Some(key.to_string()),
        msg: format!("missing field `{key}`"),
    }
}

fn number(obj: &Map<String, Value>, key: &str) -> Result<Option<f64>, PlanCmdError> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => {
            let v = n.as_f64().ok_or_else(|| bad_field(key, "not a number"))?;
            if v.is_finite() {
                Ok(Some(v))
            } else {
                Err(bad_field(key, "must be finite"))
            }
        }
        Some(_) => Err(bad_field(key, "must be a number")),
    }
}

fn required_number(obj: &Map<String, Value>, key: &str) -> Result<f64, PlanCmdError> {
    number(obj, key)?.ok_or_else(|| missing(key))
}

fn array<const K: usize>(v: &Value, key: &str) -> Result<[f64; K], PlanCmdError> {
    let arr = v
        .as_array()
        .ok_or_else(|| bad_field(key, format!("must be an array of {K} numbers")))?;
    if arr.len() != K {
        return Err(bad_field(
            key,
            format!("expected {K} numbers, got {}", arr.len()),
        ));
    }
    let mut out = [0.0; K];
    for (i, e) in arr.iter().enumerate() {
        let x = e
            .as_f64()
            .ok_or_else(|| bad_field(key, format!("element {i} must be a number")))?;
        if !x.is_finite() {
            return Err(bad_field(key, format!("element {i} must be finite")));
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
        Some(_) => return Err(bad_field(key, "must be a number or an array of 3 numbers")),
    };
    if let Some(i) = v.iter().position(|x| *x <= 0.0) {
        return Err(bad_field(
            key,
            format!("limits must be > 0 (got {} on axis {i})", v[i]),
        ));
    }
    Ok(Some(v))
}

/// One problem, read and checked.
#[derive(Debug, Clone, Copy)]
struct Problem {
    x0: [f64; 9],
    t0: f64,
    /// `None`: the shortest final time.
    t_n: Option<f64>,
    target: [f64; 3],
    n: usize,
    limits: Limits,
    weights: Weights,
    max_duration: f64,
}

fn parse_problem(obj: &Map<String, Value>) -> Result<Problem, PlanCmdError> {
    if let Some(k) = obj.keys().find(|k| !FIELDS.contains(&k.as_str())) {
        return Err(PlanCmdError::Input {
            field: Some(k.clone()),
            msg: format!(
                "unknown field `{k}` (expected one of {})",
                FIELDS.join(", ")
            ),
        });
    }
    let x0 = array::<9>(obj.get("x0").ok_or_else(|| missing("x0"))?, "x0")?;
    let target = array::<3>(
        obj.get("target").ok_or_else(|| missing("target"))?,
        "target",
    )?;
    let t0 = required_number(obj, "t0")?;
    let t_n = number(obj, "tN")?;
    if let Some(t_n) = t_n {
        if t_n <= t0 {
            return Err(bad_field(
                "tN",
                format!("must be greater than t0 ({t_n} ≤ {t0})"),
            ));
        }
    }
    let max_duration = match (number(obj, "max_duration")?, t_n) {
        (None, _) => MinTimeConfig::default().max_duration,
        (Some(_), Some(_)) => {
            return Err(bad_field(
                "max_duration",
                "only with tN null (the shortest final time)",
            ))
        }
        (Some(d), None) if d > 0.0 => d,
        (Some(d), None) => return Err(bad_field("max_duration", format!("must be > 0 (got {d})"))),
    };
    let n = match obj.get("N") {
        None | Some(Value::Null) => 11,
        Some(v) => match v.as_u64() {
            Some(n) if (2..=1000).contains(&n) => n as usize,
            _ => return Err(bad_field("N", "must be an integer between 2 and 1000")),
        },
    };
    let need = |key: &str| -> Result<[f64; 3], PlanCmdError> {
        per_axis(obj, key)?.ok_or_else(|| missing(key))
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
            return Err(bad_field("Q", "weights must be ≥ 0"));
        }
        weights.q_pos = q[0];
        weights.q_vel = q[1];
        weights.q_acc = q[2];
    }
    if let Some(r) = number(obj, "R")? {
        if r <= 0.0 {
            return Err(bad_field("R", "must be > 0"));
        }
        weights.r = r;
    }
    Ok(Problem {
        x0,
        t0,
        t_n,
        target,
        n,
        limits,
        weights,
        max_duration,
    })
}

/// Solvers kept across the problems of a stream: rebuilt only when N, the
/// weights or whether `s_max` exists change (limit values are updated in place).
#[derive(Debug, Default)]
pub struct Solvers {
    current: Option<(usize, Weights, bool, MinTimeSolver)>,
}

impl Solvers {
    fn get(&mut self, pb: &Problem) -> Result<&mut MinTimeSolver, PlanCmdError> {
        let key = (pb.n, pb.weights, pb.limits.s_max.is_some());
        let reuse = matches!(&self.current, Some((n, w, s, _)) if (*n, *w, *s) == key);
        if !reuse {
            let cfg = MinTimeConfig {
                n: pb.n,
                weights: pb.weights,
                limits: pb.limits,
                max_duration: pb.max_duration,
                ..MinTimeConfig::default()
            };
            let m = MinTimeSolver::new(&cfg).map_err(|e| bad(e.to_string()))?;
            self.current = Some((key.0, key.1, key.2, m));
        }
        let Some((_, _, _, m)) = self.current.as_mut() else {
            return Err(PlanCmdError::Internal("no solver".into()));
        };
        m.set_limits(pb.limits).map_err(|e| bad(e.to_string()))?;
        m.set_max_duration(pb.max_duration)
            .map_err(|e| bad_field("max_duration", e))?;
        Ok(m)
    }
}

fn method_name(m: SolveMethod) -> Result<Value, PlanCmdError> {
    serde_json::to_value(m).map_err(|e| PlanCmdError::Internal(e.to_string()))
}

fn micros(start: Instant) -> f64 {
    (start.elapsed().as_secs_f64() * 1e7).round() / 10.0
}

/// Solves the problem given as JSON text; returns the JSON answer.
pub fn solve_json(input: &str) -> Result<Value, PlanCmdError> {
    let root: Value = serde_json::from_str(input).map_err(|e| bad(format!("invalid JSON: {e}")))?;
    solve_value(&root, &mut Solvers::default())
}

/// Solves one parsed problem with the (cached) solvers; returns the answer.
pub fn solve_value(root: &Value, solvers: &mut Solvers) -> Result<Value, PlanCmdError> {
    let obj = root
        .as_object()
        .ok_or_else(|| bad("the problem must be a JSON object"))?;
    let pb = parse_problem(obj)?;
    let m = solvers.get(&pb)?;
    let mut out = match pb.t_n {
        Some(t_n) => fixed_time(m, &pb, t_n)?,
        None => shortest_time(m, &pb)?,
    };
    if let (Some(id), Some(o)) = (obj.get("id"), out.as_object_mut()) {
        o.insert("id".into(), id.clone());
    }
    Ok(out)
}

fn fixed_time(m: &mut MinTimeSolver, pb: &Problem, t_n: f64) -> Result<Value, PlanCmdError> {
    let solver = m.horizon_solver();
    let hp = HorizonProblem {
        x0: pb.x0,
        t0: pb.t0,
        t_n,
        target: pb.target,
    };
    let start = Instant::now();
    let report = solver.solve(&hp).map_err(|e| bad(e.to_string()))?;
    let solve_us = micros(start);
    let feasible = report.status == SolveStatus::Solved;
    let status =
        serde_json::to_value(report.status).map_err(|e| PlanCmdError::Internal(e.to_string()))?;
    Ok(json!({
        "feasible": feasible,
        "status": status,
        "tN": t_n,
        "t": solver.times(),
        "x": if feasible { json!(solver.states()) } else { json!([]) },
        "u": if feasible { json!(solver.inputs()) } else { json!([]) },
        "cost": if feasible { json!(report.cost) } else { Value::Null },
        "iterations": report.iterations,
        "method": method_name(report.method)?,
        "solve_us": solve_us,
    }))
}

fn shortest_time(m: &mut MinTimeSolver, pb: &Problem) -> Result<Value, PlanCmdError> {
    let start = Instant::now();
    let res = m.solve(&pb.x0, pb.t0, pb.target);
    let solve_us = micros(start);
    let r = match res {
        Ok(r) => r,
        Err(e) => {
            let (status, solves) = match &e {
                MinTimeError::NoFeasibleTime { solves, .. } => ("no_feasible_time", *solves),
                MinTimeError::StartOutsideLimits { .. } => ("start_outside_limits", 0),
                MinTimeError::TargetOutsideLimits { .. } => ("target_outside_limits", 0),
                MinTimeError::Qp(_) | MinTimeError::Config { .. } => {
                    return Err(bad(e.to_string()))
                }
            };
            return Ok(json!({
                "feasible": false,
                "status": status,
                "reason": e.to_string(),
                "tN": Value::Null,
                "t": [],
                "x": [],
                "u": [],
                "cost": Value::Null,
                "iterations": 0,
                "solves": solves,
                "method": Value::Null,
                "solve_us": solve_us,
            }));
        }
    };
    Ok(json!({
        "feasible": true,
        "status": "solved",
        "tN": r.t_n,
        "duration": r.duration,
        "lower_bound": r.lower_bound,
        "t": m.times(),
        "x": m.states(),
        "u": m.inputs(),
        "cost": r.answer.cost,
        "iterations": r.iterations,
        "solves": r.solves,
        "between_sample_rejections": r.between_sample_rejections,
        "method": method_name(r.answer.method)?,
        "solve_us": solve_us,
    }))
}

/// Whether `line` alone is a complete JSON object starting in column 0.
fn whole_object(line: &str) -> bool {
    line.starts_with('{') && serde_json::from_str::<Map<String, Value>>(line).is_ok()
}

/// Answers one problem text (which started at line `at`) on `out`, flushed;
/// updates the exit code. Returns false if `out` is gone.
fn answer(
    text: &str,
    at: usize,
    solvers: &mut Solvers,
    code: &mut i32,
    out: &mut impl Write,
    err: &mut impl Write,
) -> bool {
    let parsed: Result<Value, String> =
        serde_json::from_str(text).map_err(|e| format!("invalid JSON: {e}"));
    let result = match &parsed {
        Ok(v) => solve_value(v, solvers),
        Err(msg) => Err(bad(msg.clone())),
    };
    let reply = match result {
        Ok(v) => v,
        Err(e) => {
            let _ = writeln!(err, "dtp plan: line {at}: {e}");
            let (field, severity) = match &e {
                PlanCmdError::Input { field, .. } => (field.clone(), 2),
                PlanCmdError::Internal(_) => (None, 1),
            };
            if *code != 1 {
                *code = severity;
            }
            let mut v = json!({"error": e.to_string(), "field": field, "line": at});
            if let Some(id) = parsed.as_ref().ok().and_then(|p| p.get("id")) {
                v["id"] = id.clone();
            }
            v
        }
    };
    writeln!(out, "{reply}").and_then(|_| out.flush()).is_ok()
}

/// What answering the problems of one stream keeps.
struct Stream<O, E> {
    solvers: Solvers,
    code: i32,
    answered: usize,
    out: O,
    err: E,
}

impl<O: Write, E: Write> Stream<O, E> {
    /// Answers the problem `text` (from line `at`); false when stdout failed.
    fn answer(&mut self, text: &str, at: usize) -> bool {
        self.answered += 1;
        answer(
            text,
            at,
            &mut self.solvers,
            &mut self.code,
            &mut self.out,
            &mut self.err,
        )
    }
}

/// Answers the problems read from `input`, one line each on `out` (flushed
/// after each); messages for bad input go to `err`. Returns the exit code
/// (module docs).
pub fn serve(mut input: impl BufRead, out: impl Write, err: impl Write) -> i32 {
    let mut s = Stream {
        solvers: Solvers::default(),
        code: 0,
        answered: 0,
        out,
        err,
    };
    let mut pending = String::new();
    let mut first_line = 0usize;
    let mut line_no = 0usize;
    let mut line = String::new();
    loop {
        line.clear();
        match input.read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) => {
                let _ = writeln!(s.err, "dtp plan: cannot read stdin: {e}");
                return 1;
            }
        }
        line_no += 1;
        if pending.trim().is_empty() {
            pending.clear();
            if line.trim().is_empty() {
                continue;
            }
            first_line = line_no;
        } else if whole_object(line.trim_end()) {
            // The pending text was a truncated problem: answer it, start anew.
            if !s.answer(&pending, first_line) {
                return 1;
            }
            pending.clear();
            first_line = line_no;
        }
        pending.push_str(&line);
        match serde_json::from_str::<Value>(&pending) {
            Err(e) if e.is_eof() => continue,
            _ => {
                if !s.answer(&pending, first_line) {
                    return 1;
                }
                pending.clear();
            }
        }
    }
    if !pending.trim().is_empty() && !s.answer(&pending, first_line) {
        return 1;
    }
    if s.answered == 0 {
        let _ = writeln!(
            s.err,
            "dtp plan: no problem on stdin (expected a JSON object)"
        );
        return 2;
    }
    s.code
}

// A test fails by panicking.
#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const OK: &str = r#"{"x0":[0,0,0,0,0,0,0,0,0],"t0":0,"tN":10,"target":[0.2,-0.2,0.05],
        "v_max":0.2,"a_max":[5,5,5],"j_max":100}"#;

    fn err(input: &str) -> String {
        match solve_json(input) {
            Err(PlanCmdError::Input { msg, .. }) => msg,
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    fn one_line(s: &str) -> String {
        s.replace('\n', " ")
    }

    /// Runs `serve` on text; (code, answers, stderr).
    fn serve_text(input: &str) -> (i32, Vec<Value>, String) {
        let mut out = Vec::new();
        let mut e = Vec::new();
        let code = serve(input.as_bytes(), &mut out, &mut e);
        let answers = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (code, answers, String::from_utf8(e).unwrap())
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
        assert_eq!(out["tN"], 10.0);
        assert_eq!(out["method"], "equality_kkt");
        assert!(out["solve_us"].as_f64().unwrap() >= 0.0);
    }

    #[test]
    fn infeasible_is_an_answer_not_an_error() {
        let out = solve_json(&OK.replace("\"tN\":10", "\"tN\":0.5")).unwrap();
        assert_eq!(out["feasible"], false);
        assert_eq!(out["status"], "infeasible");
        assert!(out["cost"].is_null());
        assert_eq!(out["method"], "clarabel");
    }

    #[test]
    fn tn_null_or_absent_is_the_shortest_final_time() {
        for input in [
            OK.replace("\"tN\":10", "\"tN\":null"),
            OK.replace("\"tN\":10,", ""),
        ] {
            let out = solve_json(&input).unwrap();
            assert_eq!(out["feasible"], true, "{out}");
            let t_n = out["tN"].as_f64().unwrap();
            assert!(t_n > 1.0894 && t_n < 1.3, "{t_n}");
            assert_eq!(out["t"][11].as_f64().unwrap(), t_n);
            assert_eq!(out["duration"].as_f64().unwrap(), t_n);
            assert!(out["solves"].as_u64().unwrap() >= 2);
            assert!(["clarabel", "equality_kkt", "active_set"]
                .contains(&out["method"].as_str().unwrap_or("")));
            assert!((out["x"][11][0].as_f64().unwrap() - 0.2).abs() < 1e-6);
            // The fixed-time QP at that tN is feasible too.
            let fixed = solve_json(&OK.replace("\"tN\":10", &format!("\"tN\":{t_n}"))).unwrap();
            assert_eq!(fixed["feasible"], true);
        }
    }

    #[test]
    fn no_feasible_time_up_to_the_bound_is_an_answer() {
        let out = solve_json(&OK.replace("\"tN\":10", "\"tN\":null,\"max_duration\":0.5")).unwrap();
        assert_eq!(out["feasible"], false);
        assert_eq!(out["status"], "no_feasible_time");
        assert!(out["reason"].as_str().unwrap().contains("0.5 s"));
        assert!(out["tN"].is_null());
        let moving = OK
            .replace("\"tN\":10", "\"tN\":null")
            .replace("[0,0,0,0,0,0,0,0,0]", "[0,0.3,0,0,0,0,0,0,0]");
        let out = solve_json(&moving).unwrap();
        assert_eq!(out["status"], "start_outside_limits", "{out}");
    }

    #[test]
    fn bad_input_names_the_field() {
        assert!(err(&OK.replace("\"t0\":0,", "")).contains("`t0`"));
        assert!(err(&OK.replace("[0.2,-0.2,0.05]", "[0.2,-0.2]")).contains("`target`"));
        assert!(err(&OK.replace("\"tN\":10", "\"tN\":0")).contains("`tN`"));
        assert!(err(&OK.replace("\"tN\":10", "\"tN\":\"soon\"")).contains("`tN`"));
        assert!(err(&OK.replace("\"v_max\":0.2", "\"v_max\":-0.2")).contains("`v_max`"));
        assert!(err(&OK.replace("\"j_max\":100", "\"j_max\":\"fast\"")).contains("`j_max`"));
        assert!(err(&OK.replace("\"t0\":0", "\"t0\":NaN")).contains("invalid JSON"));
        assert!(err(&OK.replace("\"t0\":0", "\"t0\":0,\"speed\":1")).contains("`speed`"));
        assert!(err(&OK.replace("\"t0\":0", "\"t0\":0,\"N\":1")).contains("`N`"));
        assert!(
            err(&OK.replace("\"t0\":0", "\"t0\":0,\"max_duration\":5")).contains("`max_duration`")
        );
        assert!(
            err(&OK.replace("\"tN\":10", "\"tN\":null,\"max_duration\":-5"))
                .contains("`max_duration`")
        );
        assert!(err("[1,2]").contains("object"));
        assert!(err("").contains("invalid JSON"));
    }

    #[test]
    fn json_lines_get_one_answer_each_and_bad_lines_do_not_stop_the_stream() {
        let ok = one_line(OK);
        let input = format!(
            "{ok}\n\n{}\nnot json\n{}\n{}\n",
            OK.replace("\"tN\":10", "\"tN\":null,\"id\":\"b\"")
                .replace('\n', " "),
            ok.replace("\"x0\":[0,0,0,0,0,0,0,0,0]", "\"x0\":[0,0],\"id\":7"),
            ok.replace("[0.2,-0.2,0.05]", "[0.1,0.1,0.1]"),
        );
        let (code, a, e) = serve_text(&input);
        assert_eq!(code, 2);
        assert_eq!(a.len(), 5, "{a:?}");
        assert_eq!(a[0]["feasible"], true);
        assert_eq!(a[1]["id"], "b");
        assert!(a[1]["tN"].as_f64().is_some());
        assert_eq!(a[2]["line"], 4);
        assert!(a[2]["error"].as_str().unwrap().contains("invalid JSON"));
        assert!(a[2]["field"].is_null());
        assert_eq!(a[3]["field"], "x0");
        assert_eq!(a[3]["id"], 7);
        assert_eq!(a[3]["line"], 5);
        assert_eq!(a[4]["feasible"], true);
        assert_eq!(e.lines().count(), 2, "{e}");
        assert!(e.contains("line 5: field `x0`"), "{e}");
    }

    #[test]
    fn a_pretty_object_is_one_problem_and_a_truncated_line_is_not_glued_to_the_next() {
        let (code, a, _) = serve_text(OK);
        assert_eq!((code, a.len()), (0, 1));
        assert_eq!(a[0]["feasible"], true);
        let pretty =
            serde_json::to_string_pretty(&serde_json::from_str::<Value>(OK).unwrap()).unwrap();
        let (code, a, _) = serve_text(&format!("{pretty}\n{pretty}\n"));
        assert_eq!((code, a.len()), (0, 2));
        let ok = one_line(OK);
        let (code, a, _) = serve_text(&format!("{}\n{ok}\n", &ok[..40]));
        assert_eq!((code, a.len()), (2, 2), "{a:?}");
        assert!(a[0]["error"].as_str().unwrap().contains("invalid JSON"));
        assert_eq!(a[1]["feasible"], true);
        // Truncated at the end of the input.
        let (code, a, _) = serve_text(&ok[..40]);
        assert_eq!((code, a.len()), (2, 1));
        let (code, a, e) = serve_text("\n  \n");
        assert_eq!((code, a.len()), (2, 0));
        assert!(e.contains("no problem"));
    }

    #[test]
    fn solvers_are_reused_only_when_the_structure_matches() {
        // 1.3 s for 0.2 m at 0.2 m/s: v_max is active, so its value matters.
        let tight = OK.replace("\"tN\":10", "\"tN\":1.3");
        let mut s = Solvers::default();
        let v: Value = serde_json::from_str(&tight).unwrap();
        let a = solve_value(&v, &mut s).unwrap();
        let v2: Value =
            serde_json::from_str(&tight.replace("\"v_max\":0.2", "\"v_max\":0.3")).unwrap();
        let b = solve_value(&v2, &mut s).unwrap();
        let c = solve_value(&v, &mut s).unwrap();
        assert_eq!(a["x"], c["x"]);
        assert_ne!(a["x"], b["x"]);
        let v3: Value =
            serde_json::from_str(&tight.replace("\"tN\":1.3", "\"tN\":1.3,\"s_max\":1")).unwrap();
        assert_eq!(solve_value(&v3, &mut s).unwrap()["feasible"], true);
        let fresh = solve_json(&tight.replace("\"v_max\":0.2", "\"v_max\":0.3")).unwrap();
        assert_eq!(b["x"], fresh["x"]);
    }
}
