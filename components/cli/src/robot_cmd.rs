//! `dtp robot`: inspect a URDF model. Reads one JSON state
//! `{"q": [...], "v": [...], "tau": [...]}` on stdin (`v`, `tau` default to
//! zeros) and prints the dynamics, the tip pose and the tip Jacobian at it:
//! `{"qdd", "M", "g", "nle", "p", "Ct_v", "ee_pose": {"translation", "quaternion_xyzw"}, "J"}`
//! (`J` is 6 rows × dof, linear rows first, base frame; `qdd` by ABA; `p` the
//! generalised momentum M v and `Ct_v` = Cᵀ(q, v) v, the momentum observer's
//! terms, from the one recursive pass it uses).
//! With `--info` it prints the chain (joints with limits, moving links with
//! their lumped mass) instead; unbounded limits print as `null`.
//! Exit codes: 0 success, 1 output failure, 2 bad input (one line on stderr
//! naming what is wrong).

use dtp_robot::{RobotError, RobotModel};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// URDF file (default: the shipped arm, embedded in this binary).
    #[arg(long)]
    pub urdf: Option<std::path::PathBuf>,
    /// Base link of the chain (gravity and all outputs are in its frame).
    #[arg(long, default_value = dtp_robot::arm6::BASE_LINK)]
    pub base: String,
    /// Tip link of the chain.
    #[arg(long, default_value = dtp_robot::arm6::TIP_LINK)]
    pub tip: String,
    /// Gravity in the base frame, "gx,gy,gz" in m/s² (default 0,0,-9.81).
    #[arg(long, allow_hyphen_values = true)]
    pub gravity: Option<String>,
    /// Print the joints (name, kind, limits) and links, then exit.
    #[arg(long)]
    pub info: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    q: Vec<f64>,
    #[serde(default)]
    v: Option<Vec<f64>>,
    #[serde(default)]
    tau: Option<Vec<f64>>,
}

#[derive(Serialize)]
struct EePose {
    translation: [f64; 3],
    quaternion_xyzw: [f64; 4],
}

#[derive(Serialize)]
struct Output {
    qdd: Vec<f64>,
    #[serde(rename = "M")]
    m: Vec<Vec<f64>>,
    g: Vec<f64>,
    nle: Vec<f64>,
    p: Vec<f64>,
    #[serde(rename = "Ct_v")]
    ct_v: Vec<f64>,
    ee_pose: EePose,
    #[serde(rename = "J")]
    j: Vec<Vec<f64>>,
}

#[derive(Serialize)]
struct JointOut<'a> {
    name: &'a str,
    kind: &'a str,
    lower: Option<f64>,
    upper: Option<f64>,
    velocity_limit: f64,
    effort_limit: f64,
}

#[derive(Serialize)]
struct LinkOut<'a> {
    name: &'a str,
    mass: f64,
    lumped: &'a [String],
}

#[derive(Serialize)]
struct Info<'a> {
    base: &'a str,
    tip: &'a str,
    dof: usize,
    gravity: [f64; 3],
    joints: Vec<JointOut<'a>>,
    links: Vec<LinkOut<'a>>,
}

/// A bad-input failure: one line naming what is wrong.
struct BadInput(String);

impl From<RobotError> for BadInput {
    fn from(e: RobotError) -> Self {
        BadInput(e.to_string())
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn parse_gravity(s: &str) -> Result<[f64; 3], BadInput> {
    let bad = || {
        BadInput(format!(
            "--gravity: expected three finite numbers gx,gy,gz, got '{s}'"
        ))
    };
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut g = [0.0; 3];
    for (gi, p) in g.iter_mut().zip(&parts) {
        *gi = p.trim().parse::<f64>().map_err(|_| bad())?;
        if !gi.is_finite() {
            return Err(bad());
        }
    }
    Ok(g)
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn info_json(m: &RobotModel) -> Result<String, BadInput> {
    let joints = m
        .joints()
        .iter()
        .map(|j| JointOut {
            name: &j.name,
            kind: j.kind.as_str(),
            lower: finite(j.lower),
            upper: finite(j.upper),
            velocity_limit: j.velocity_limit,
            effort_limit: j.effort_limit,
        })
        .collect();
    let links = m
        .link_names()
        .iter()
        .enumerate()
        .map(|(i, name)| LinkOut {
            name,
            mass: m.body_mass(i).unwrap_or(0.0),
            lumped: m.lumped_links(i),
        })
        .collect();
    let info = Info {
        base: m.base_link(),
        tip: m.tip_link(),
        dof: m.dof(),
        gravity: m.gravity(),
        joints,
        links,
    };
    serde_json::to_string_pretty(&info).map_err(|e| BadInput(format!("info: {e}")))
}

fn state_json(m: &RobotModel, stdin: &str) -> Result<String, BadInput> {
    let input: Input = serde_json::from_str(stdin)
        .map_err(|e| BadInput(format!("stdin: invalid JSON state: {e}")))?;
    let n = m.dof();
    let v = input.v.unwrap_or_else(|| vec![0.0; n]);
    let tau = input.tau.unwrap_or_else(|| vec![0.0; n]);
    // Name the JSON fields (v, not the model's "qd") in size errors.
    for (what, x) in [("q", &input.q), ("v", &v), ("tau", &tau)] {
        if x.len() != n {
            return Err(BadInput(format!(
                "{what}: got {} values, expected {n} (dof of {} -> {})",
                x.len(),
                m.base_link(),
                m.tip_link()
            )));
        }
        if let Some(i) = x.iter().position(|a| !a.is_finite()) {
            return Err(BadInput(format!("{what}[{i}] is not finite")));
        }
    }
    let q = &input.q;
    let mut d = m.new_data();
    let qdd = m.forward_dynamics(&mut d, q, &v, &tau)?.as_slice().to_vec();
    if qdd.iter().any(|x| !x.is_finite()) {
        return Err(BadInput(
            "model: mass matrix is singular at this state (qdd not finite)".to_string(),
        ));
    }
    let mm = m.mass_matrix(&mut d, q)?;
    let mrows = (0..n)
        .map(|r| mm.row(r).iter().copied().collect())
        .collect();
    let g = m.gravity_torques(&mut d, q)?.as_slice().to_vec();
    let nle = m.nonlinear_effects(&mut d, q, &v)?.as_slice().to_vec();
    let mt = m.momentum_terms(&mut d, q, &v)?;
    let (p, ct_v) = (
        mt.momentum.as_slice().to_vec(),
        mt.coriolis_transpose_qd.as_slice().to_vec(),
    );
    let pose = m.tip_pose(&mut d, q)?;
    let t = pose.translation.vector;
    let quat = pose.rotation.into_inner().coords; // (x, y, z, w)
    let jac = m.tip_jacobian(&mut d, q)?;
    let jrows = (0..6)
        .map(|r| jac.row(r).iter().copied().collect())
        .collect();
    let out = Output {
        qdd,
        m: mrows,
        g,
        nle,
        p,
        ct_v,
        ee_pose: EePose {
            translation: [t.x, t.y, t.z],
            quaternion_xyzw: [quat.x, quat.y, quat.z, quat.w],
        },
        j: jrows,
    };
    serde_json::to_string(&out).map_err(|e| BadInput(format!("output: {e}")))
}

fn run_inner(a: &Args) -> Result<String, BadInput> {
    let mut model = match &a.urdf {
        Some(path) => RobotModel::from_urdf_file(path, &a.base, &a.tip)?,
        None => RobotModel::from_urdf_str(dtp_robot::arm6::URDF, &a.base, &a.tip)?,
    };
    if let Some(g) = &a.gravity {
        model.set_gravity(parse_gravity(g)?);
    }
    if a.info {
        return info_json(&model);
    }
    let mut buf = String::new();
    std::io::stdin()
        .read_to_string(&mut buf)
        .map_err(|e| BadInput(format!("stdin: {e}")))?;
    state_json(&model, &buf)
}

/// Runs `dtp robot`; returns the process exit code.
pub fn run(a: Args) -> i32 {
    match run_inner(&a) {
        Ok(s) => {
            let mut out = std::io::stdout().lock();
            match writeln!(out, "{s}").and_then(|_| out.flush()) {
                Ok(()) => 0,
                Err(e) => {
                    eprintln!("dtp robot: cannot write output: {e}");
                    1
                }
            }
        }
        Err(BadInput(msg)) => {
            eprintln!("dtp robot: {}", one_line(&msg));
            2
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> RobotModel {
        dtp_robot::arm6::load().expect("arm")
    }

    #[test]
    fn gravity_parsing() {
        assert_eq!(parse_gravity("0, 0,-9.81").ok(), Some([0.0, 0.0, -9.81]));
        assert!(parse_gravity("0,0").is_err());
        assert!(parse_gravity("0,0,x").is_err());
        assert!(parse_gravity("0,0,inf").is_err());
    }

    #[test]
    fn state_output_is_consistent_and_bad_input_is_named() {
        let m = model();
        let s = state_json(
            &m,
            r#"{"q": [0.1, -1.2, 1.5, -1.0, -1.5, 0.3], "v": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]}"#,
        )
        .ok()
        .expect("ok");
        let v: serde_json::Value = serde_json::from_str(&s).expect("json");
        assert_eq!(v["M"].as_array().map(|r| r.len()), Some(6));
        assert_eq!(v["J"].as_array().map(|r| r.len()), Some(6));
        assert_eq!(v["J"][0].as_array().map(|r| r.len()), Some(6));
        assert_eq!(
            v["ee_pose"]["quaternion_xyzw"].as_array().map(|r| r.len()),
            Some(4)
        );
        // qdd with tau = 0 solves M qdd = -nle
        let get = |k: &str| -> Vec<f64> {
            v[k].as_array()
                .expect(k)
                .iter()
                .map(|x| x.as_f64().expect("num"))
                .collect()
        };
        let (qdd, nle) = (get("qdd"), get("nle"));
        for r in 0..6 {
            let row: f64 = (0..6)
                .map(|c| v["M"][r][c].as_f64().expect("M") * qdd[c])
                .sum();
            assert!((row + nle[r]).abs() < 1e-9 * (1.0 + nle[r].abs()));
        }
        for (bad, needle) in [
            ("{", "invalid JSON"),
            (r#"{"q": [0, 0]}"#, "q: got 2"),
            (r#"{"q": [0,0,0,0,0,0], "v": [1]}"#, "v: got 1"),
            (
                r#"{"q": [0,0,0,0,0,0], "tau": [1,2,3,4,5,6,7]}"#,
                "tau: got 7",
            ),
            (
                r#"{"q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}"#,
                "unknown field",
            ),
            (r#"{"q": [0,0,0,0,0,NaN]}"#, "invalid JSON"),
            (r#"{"q": [0,0,0,0,0,1e999]}"#, "invalid JSON"),
        ] {
            match state_json(&m, bad) {
                Err(BadInput(msg)) => assert!(msg.contains(needle), "{bad}: {msg}"),
                Ok(_) => panic!("accepted {bad}"),
            }
        }
    }

    #[test]
    fn info_lists_joints_and_links() {
        let s = info_json(&model()).ok().expect("info");
        let v: serde_json::Value = serde_json::from_str(&s).expect("json");
        assert_eq!(v["dof"], 6);
        assert_eq!(v["joints"][0]["name"], "shoulder_pan_joint");
        assert_eq!(v["links"][5]["name"], "wrist_3_link");
    }
}
