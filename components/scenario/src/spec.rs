//! Scenario definitions: the paper's Sec. V motions built in, users' own as
//! TOML or JSON5 files (same schema; see `deploy/scenarios/`).

use std::path::Path;

use dtp_interfaces::rotation;
use dtp_interfaces::{Disturbance, DisturbanceKind, EeStateRate, Timing};
use dtp_planner::peer::ScheduledGoal;
use dtp_planner::{PlannerConfig, Scheme};
use dtp_selector::SelectorParams;
use serde::{Deserialize, Serialize};

use dtp_params::{Params, RobotSpec};

/// Which plant the in-process runner drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantKind {
    /// 5 kg point mass under a Cartesian impedance force.
    PointMass,
    /// The URDF arm simulator under the Cartesian impedance controller.
    Arm,
}

/// Loop rates, Hz. Defaults are the paper's (Sec. V) and the simulator's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rates {
    pub mpc_hz: f64,
    pub selector_hz: f64,
    /// Plant integration rate (and the controller's unless `controller_hz`).
    pub sim_hz: f64,
    /// Controller rate, Hz (the paper's is 320): it computes a torque once
    /// per period and the plant holds it between; null (default): every
    /// plant step. `timing.controller_hz` in the parameter file.
    pub controller_hz: Option<f64>,
    /// Which EE states the controller publishes: `every_step` (default) or
    /// `when_used` (those the selector and the planner act on; 320 per
    /// second). `timing.ee_state` in the parameter file.
    pub ee_state: EeStateRate,
}

impl Default for Rates {
    fn default() -> Self {
        Rates {
            mpc_hz: 5.0,
            selector_hz: 320.0,
            sim_hz: 1000.0,
            controller_hz: None,
            ee_state: EeStateRate::EveryStep,
        }
    }
}

/// Point-mass plant of the planning issue.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointMassConfig {
    pub mass: f64,
    /// Cartesian stiffness K per axis, N/m (Table I).
    pub stiffness: f64,
    pub damping_ratio: f64,
}

impl Default for PointMassConfig {
    fn default() -> Self {
        PointMassConfig {
            mass: 5.0,
            stiffness: 900.0,
            damping_ratio: 0.7,
        }
    }
}

/// How the simulated arm differs from the controller's model:
/// mapped onto the simulator's fields of the same names
/// ([`dtp_sim::SimConfig`]); every default keeps the plant equal to the
/// model (the paper's scenarios). The point-mass plant ignores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PlantMismatch {
    /// Payload at the tip not in the model (mass kg, `com` m and `inertia`
    /// kg·m² about it, tip frame). Default none.
    pub payload: dtp_robot::Inertial,
    /// Smooth Coulomb friction per joint not in the model, N·m
    /// (`τ_c tanh(q̇ / 0.05 rad/s)`). Default none.
    pub coulomb_friction: Vec<f64>,
    /// Viscous friction per joint, N·m·s/rad; empty = the simulator's
    /// default 0.05, which the model has.
    pub viscous_friction: Vec<f64>,
    /// Plant / model mass and inertia of each moving body; empty = 1 each.
    pub link_mass_scale: Vec<f64>,
    pub link_inertia_scale: Vec<f64>,
}

impl PlantMismatch {
    /// The payload and friction of the built-in `*-mismatch` scenarios: 0.5 kg
    /// 5 cm below the flange, and Coulomb friction of 0.5…0.02 N·m.
    pub fn payload_and_friction() -> Self {
        PlantMismatch {
            payload: dtp_robot::Inertial {
                mass: 0.5,
                com: [0.0, 0.0, 0.05],
                inertia: [2e-4, 0.0, 0.0, 2e-4, 0.0, 1e-4],
            },
            coulomb_friction: vec![0.5, 0.5, 0.3, 0.05, 0.05, 0.02],
            ..PlantMismatch::default()
        }
    }
}

/// A scenario: one point-to-point goal, the planning parameters, and the
/// disturbances applied to the end-effector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Target relative to the end-effector's start position, metres (base frame).
    pub target_offset: [f64; 3],
    /// Desired motion time t_f − t_in, seconds; omitted (or null): as soon as
    /// the planner's limits allow (the shortest final time).
    #[serde(default)]
    pub duration: Option<f64>,
    /// Orientation to reach, xyzw, base frame (absolute); omitted: keep the
    /// start orientation (the paper's setting).
    #[serde(default)]
    pub orientation: Option<[f64; 4]>,
    /// When the goal is submitted, seconds.
    #[serde(default)]
    pub goal_time: f64,
    /// Simulated time to run, seconds.
    pub run_time: f64,
    #[serde(default)]
    pub scheme: Scheme,
    #[serde(default)]
    pub planner: PlannerConfig,
    /// Locking thresholds: `d_max` or `f_max`, `theta_max` or `tau_max`
    /// (eqs. 21–22, with the controller's stiffness), `locking`.
    #[serde(default)]
    pub selector: SelectorParams,
    #[serde(default)]
    pub rates: Rates,
    /// Modelled computation time of each MPC run in simulated time, seconds
    /// (fixed, so runs are reproducible bit for bit).
    #[serde(default = "default_delay")]
    pub planner_delay: f64,
    /// How each run's computation time is modelled in simulated time:
    /// `{kind = "fixed"}` (default: `planner_delay`, bit for bit) or
    /// `{kind = "random", seed, min, max, trend_runs = 8}` (a seeded
    /// sequence, reproducible; `timing.computation_time`).
    #[serde(default)]
    pub computation_time: dtp_interfaces::schedule::ComputationTime,
    /// The controller feeds the reference acceleration and the task-space
    /// Coriolis force forward (`controller.feed_forward`). Default false.
    #[serde(default)]
    pub feed_forward: bool,
    #[serde(default)]
    pub point_mass: PointMassConfig,
    #[serde(default)]
    pub disturbances: Vec<Disturbance>,
    /// How the simulated arm differs from the controller's model; default:
    /// not at all.
    #[serde(default)]
    pub mismatch: PlantMismatch,
}

fn default_delay() -> f64 {
    0.015
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    #[error(
        "unknown scenario `{0}` (built in: free, interrupted, quicker, fastest, reorient, free-mismatch, interrupted-mismatch, bump; or a .toml/.json5 file)"
    )]
    Unknown(String),
    #[error("cannot read {path}: {err}")]
    Read { path: String, err: std::io::Error },
    #[error("{path}: {msg}")]
    Parse { path: String, msg: String },
    #[error("scenario `{name}`: {field}: {msg}")]
    Invalid {
        name: String,
        field: String,
        msg: String,
    },
}

/// Hold used by the built-in scenarios: a person's grip, stiff enough to keep
/// the tip within millimetres against the impedance force.
pub const HOLD: DisturbanceKind = DisturbanceKind::hold(20000.0, 400.0);

/// The hold of the built-in `reorient` scenario: the grip of `HOLD` that
/// also holds the tool's orientation, twice as stiff as the controller's
/// 150 N·m/rad. (The tool axis of the shipped arm has 2.6e-4 kg·m² of
/// inertia: a much stiffer or more damped grip needs the semi-implicit
/// integrator, see the sim's docs.)
pub const HOLD_POSE: DisturbanceKind = DisturbanceKind::Hold {
    stiffness: 20000.0,
    damping: 400.0,
    rot_stiffness: Some(300.0),
    rot_damping: Some(0.3),
};

/// Peak of the built-in `bump` scenario's push, N.
pub const BUMP_PUSH: f64 = 20.0;

/// The shipped arm's tool orientation at its home pose (xyzw, base frame).
pub fn home_orientation() -> [f64; 4] {
    let model = dtp_robot::RobotModel::from_urdf_str(
        dtp_robot::arm6::URDF,
        dtp_robot::arm6::BASE_LINK,
        dtp_robot::arm6::TIP_LINK,
    );
    let pose = model.and_then(|m| {
        let mut d = m.new_data();
        m.tip_pose(&mut d, &dtp_robot::arm6::HOME_Q)
    });
    match pose {
        Ok(p) => {
            let q = p.rotation.quaternion();
            [q.i, q.j, q.k, q.w]
        }
        // The embedded arm always loads (a test says so).
        Err(_) => rotation::IDENTITY,
    }
}

impl Scenario {
    fn paper(name: &str, description: &str, duration: f64, hold: bool) -> Scenario {
        Scenario {
            name: name.into(),
            description: description.into(),
            target_offset: [0.2, -0.2, 0.05],
            duration: Some(duration),
            orientation: None,
            goal_time: 0.0,
            run_time: if hold { 25.0 } else { 14.0 },
            scheme: Scheme::Proposed,
            planner: PlannerConfig::default(),
            selector: SelectorParams::from_config(&dtp_selector::SelectorConfig::default()),
            rates: Rates::default(),
            planner_delay: default_delay(),
            computation_time: Default::default(),
            feed_forward: false,
            point_mass: PointMassConfig::default(),
            disturbances: if hold {
                vec![Disturbance {
                    t_start: 2.0,
                    t_end: 10.5,
                    kind: HOLD,
                }]
            } else {
                vec![]
            },
            mismatch: PlantMismatch::default(),
        }
    }

    /// The built-in scenarios: the paper's Sec. V, and two of its future
    /// work (Sec. VI).
    pub fn builtin(name: &str) -> Option<Scenario> {
        match name {
            "free" => Some(Self::paper(
                "free",
                "Free motion (Sec. V-B): +0.2, -0.2, +0.05 m in 10 s, no disturbance.",
                10.0,
                false,
            )),
            "interrupted" => Some(Self::paper(
                "interrupted",
                "Interrupted motion (Secs. V-A, V-C): held still from t = 2 s to 10.5 s.",
                10.0,
                true,
            )),
            "quicker" => Some(Self::paper(
                "quicker",
                "Quicker motion (Sec. V-D): as interrupted, with a 5 s target time.",
                5.0,
                true,
            )),
            "fastest" => Some(Scenario {
                duration: None,
                run_time: 5.0,
                ..Self::paper(
                    "fastest",
                    "Free motion as soon as the limits allow (no target time: the shortest final time).",
                    0.0,
                    false,
                )
            }),
            "reorient" => {
                let turn = rotation::exp(&[0.0, 0.0, std::f64::consts::FRAC_PI_2]);
                Some(Scenario {
                    orientation: Some(rotation::mul(&home_orientation(), &turn)),
                    run_time: 20.0,
                    disturbances: vec![Disturbance {
                        t_start: 2.0,
                        t_end: 6.0,
                        kind: HOLD_POSE,
                    }],
                    ..Self::paper(
                        "reorient",
                        "Interrupted motion while turning the tool 90° about its own axis: held (position and orientation) from t = 2 s to 6 s.",
                        10.0,
                        true,
                    )
                })
            }
            "free-mismatch" => Some(Scenario {
                mismatch: PlantMismatch::payload_and_friction(),
                ..Self::paper(
                    "free-mismatch",
                    "Free motion on a plant that is not the model: a 0.5 kg payload 5 cm below the flange and joint Coulomb friction (0.5…0.02 N·m), neither in the controller's model.",
                    10.0,
                    false,
                )
            }),
            "interrupted-mismatch" => Some(Scenario {
                mismatch: PlantMismatch::payload_and_friction(),
                ..Self::paper(
                    "interrupted-mismatch",
                    "Interrupted motion (held 2 s to 10.5 s) on the plant of free-mismatch.",
                    10.0,
                    true,
                )
            }),
            "bump" => {
                // Against the motion: minus the unit target offset.
                let off = [0.2f64, -0.2, 0.05];
                let n = off.iter().map(|v| v * v).sum::<f64>().sqrt();
                let push = off.map(|v| -BUMP_PUSH * v / n);
                Some(Scenario {
                    run_time: 25.0,
                    disturbances: vec![
                        Disturbance {
                            t_start: 2.0,
                            t_end: 3.5,
                            kind: DisturbanceKind::Push {
                                force: push,
                                ramp: 1.0,
                            },
                        },
                        // 1.5 s later, when the arm is back to the motion's
                        // speed under either trigger (a grip closing on a
                        // faster arm is a spike of the holder's damper, not
                        // the trigger's doing), a hold.
                        Disturbance {
                            t_start: 5.0,
                            t_end: 9.0,
                            kind: HOLD,
                        },
                    ],
                    ..Self::paper(
                        "bump",
                        "The free motion meets a person: a push against the motion ramping up to 20 N over 1 s from t = 2 s, held to 3.5 s, then a hold from 5 s to 9 s. Compare selector.trigger = distance, contact, either.",
                        10.0,
                        false,
                    )
                })
            }
            _ => None,
        }
    }

    pub const BUILTIN: [&'static str; 8] = [
        "free",
        "interrupted",
        "quicker",
        "fastest",
        "reorient",
        "free-mismatch",
        "interrupted-mismatch",
        "bump",
    ];

    /// A built-in name, or a path to a `.toml` / `.json5` / `.json` file.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some(s) = Self::builtin(name_or_path) {
            return Ok(s);
        }
        let path = Path::new(name_or_path);
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        if !matches!(ext, "toml" | "json5" | "json") {
            return Err(ScenarioError::Unknown(name_or_path.into()));
        }
        let text = std::fs::read_to_string(path).map_err(|err| ScenarioError::Read {
            path: name_or_path.into(),
            err,
        })?;
        let sc = Self::parse(&text, ext).map_err(|msg| ScenarioError::Parse {
            path: name_or_path.into(),
            msg,
        })?;
        sc.validate()?;
        Ok(sc)
    }

    /// Parses scenario text; `format` is `toml`, `json5` or `json`.
    pub fn parse(text: &str, format: &str) -> Result<Scenario, String> {
        match format {
            "toml" => toml::from_str(text).map_err(|e| e.to_string()),
            _ => json5::from_str(text).map_err(|e| e.to_string()),
        }
    }

    /// Checks every field, naming the bad one.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |field: &str, msg: String| ScenarioError::Invalid {
            name: self.name.clone(),
            field: field.into(),
            msg,
        };
        let pos = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be a finite number > 0 (got {v})")))
            }
        };
        if self.target_offset.iter().any(|v| !v.is_finite()) {
            return Err(bad("target_offset", "must be three finite numbers".into()));
        }
        if let Some(d) = self.duration {
            pos("duration", d)?;
        }
        if let Some(q) = self.orientation {
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(n.is_finite() && (n - 1.0).abs() <= dtp_interfaces::codec::QUATERNION_NORM_TOL) {
                return Err(bad(
                    "orientation",
                    format!("must be a unit quaternion xyzw (norm {n})"),
                ));
            }
        }
        pos("run_time", self.run_time)?;
        pos("rates.mpc_hz", self.rates.mpc_hz)?;
        pos("rates.selector_hz", self.rates.selector_hz)?;
        pos("rates.sim_hz", self.rates.sim_hz)?;
        pos("point_mass.mass", self.point_mass.mass)?;
        pos("point_mass.stiffness", self.point_mass.stiffness)?;
        pos("point_mass.damping_ratio", self.point_mass.damping_ratio)?;
        if !(self.goal_time.is_finite() && self.goal_time >= 0.0) {
            return Err(bad("goal_time", "must be ≥ 0".into()));
        }
        if !(self.planner_delay.is_finite() && self.planner_delay >= 0.0) {
            return Err(bad("planner_delay", "must be ≥ 0".into()));
        }

        for (name, hz) in [
            ("rates.mpc_hz", self.rates.mpc_hz),
            ("rates.selector_hz", self.rates.selector_hz),
            ("rates.sim_hz", self.rates.sim_hz),
        ] {
            // The runner keeps time in whole microseconds.
            let us = 1e6 / hz;
            if (us - us.round()).abs() > 1e-6 || us < 1.0 {
                return Err(bad(
                    name,
                    format!("the period 1/{hz} s must be a whole number of microseconds"),
                ));
            }
        }
        // The rates together: planner no faster than the selector, one run
        // in flight (the delay lets the next run see the horizon).
        self.params().timing.validate().map_err(|e| {
            let field = match e.field {
                "timing.planner_latency" => "planner_delay",
                "timing.planner_hz" => "rates.mpc_hz",
                "timing.controller_hz" => "rates.controller_hz",
                "timing.computation_time" => "computation_time",
                "timing.selector_hz" => "rates.selector_hz",
                other => other,
            };
            bad(field, e.reason)
        })?;
        self.planner
            .validate()
            .map_err(|e| bad("planner", e.to_string()))?;
        self.selector
            .resolve(&dtp_controller::ControllerConfig::default().stiffness)
            .map_err(|e| bad("selector", e.to_string()))?;
        for (i, d) in self.disturbances.iter().enumerate() {
            let field = format!("disturbances[{i}]");
            if !(d.t_start.is_finite()
                && d.t_end.is_finite()
                && d.t_end > d.t_start
                && d.t_start >= 0.0)
            {
                return Err(bad(&field, "needs 0 ≤ t_start < t_end".into()));
            }
            match d.kind {
                DisturbanceKind::Hold {
                    stiffness,
                    damping,
                    rot_stiffness,
                    rot_damping,
                } => {
                    if !(stiffness.is_finite()
                        && stiffness > 0.0
                        && damping.is_finite()
                        && damping >= 0.0)
                    {
                        return Err(bad(&field, "hold needs stiffness > 0, damping ≥ 0".into()));
                    }
                    let (kr, dr) = (rot_stiffness.unwrap_or(0.0), rot_damping.unwrap_or(0.0));
                    if !(kr.is_finite() && kr >= 0.0 && dr.is_finite() && dr >= 0.0) {
                        return Err(bad(
                            &field,
                            "hold needs rot_stiffness ≥ 0, rot_damping ≥ 0".into(),
                        ));
                    }
                }
                DisturbanceKind::Push { force, ramp } => {
                    if force.iter().any(|f| !f.is_finite()) || !(ramp.is_finite() && ramp >= 0.0) {
                        return Err(bad(&field, "push needs a finite force and ramp ≥ 0".into()));
                    }
                }
            }
        }
        Ok(())
    }

    /// The scenario as the runner uses it: the scheme's selector setting.
    pub fn effective_selector(&self) -> SelectorParams {
        let mut s = self.selector;
        if self.scheme == Scheme::Baseline {
            s.locking = false;
        }
        s
    }

    pub fn effective_planner(&self) -> PlannerConfig {
        PlannerConfig {
            scheme: self.scheme,
            ..self.planner
        }
    }

    /// The peers' parameters for this scenario on the arm: the scenario's
    /// planner, selector, rates, planner delay, goal (relative to the first
    /// measured position) and disturbances; the shipped arm at its home pose.
    pub fn params(&self) -> Params {
        let dt = 1.0 / self.rates.sim_hz;
        Params {
            timing: Timing {
                dt,
                selector_hz: self.rates.selector_hz,
                planner_hz: self.rates.mpc_hz,
                planner_latency: self.planner_delay,
                computation_time: self.computation_time,
                controller_hz: self.rates.controller_hz,
                ee_state: self.rates.ee_state,
            },
            planner: self.effective_planner(),
            selector: self.effective_selector(),
            controller: dtp_controller::ControllerConfig {
                feed_forward: self.feed_forward,
                ..dtp_controller::ControllerConfig::default()
            },
            observer: dtp_controller::ObserverConfig::default(),
            sim: dtp_sim::SimConfig {
                dt,
                payload: self.mismatch.payload,
                coulomb_friction: self.mismatch.coulomb_friction.clone(),
                viscous_friction: self.mismatch.viscous_friction.clone(),
                link_mass_scale: self.mismatch.link_mass_scale.clone(),
                link_inertia_scale: self.mismatch.link_inertia_scale.clone(),
                ..dtp_sim::SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
            },
            robot: RobotSpec::default(),
            goals: vec![ScheduledGoal {
                t: self.goal_time,
                target: self.target_offset,
                duration: self.duration,
                orientation: self.orientation,
                relative: true,
            }],
            disturbances: self.disturbances.clone(),
            safety: self.safety(),
        }
    }

    /// The safe-state rules for this scenario: the defaults, except that the
    /// baseline scheme lets the controller follow a reference however far
    /// (1 m), so that it shows what the paper's baseline does to a person
    /// holding the arm.
    fn safety(&self) -> dtp_params::Safety {
        let mut s = dtp_params::Safety::default();
        if self.scheme == Scheme::Baseline {
            s.controller.max_reference_offset = Some(1.0);
        }
        s
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// `deploy/params/interrupted.json` (the real-time Python test starts
    /// from it) is the built-in interrupted scenario's parameters as `dtp up`
    /// writes them (q0 filled in; the URDF path aside).
    #[test]
    fn the_shipped_interrupted_params_file_is_the_builtin_scenarios() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/params/interrupted.json"
        );
        let mut file: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let mut p = Scenario::builtin("interrupted").unwrap().params();
        p.sim = p.sim_config(6);
        let mut want = serde_json::to_value(&p).unwrap();
        for v in [&mut file, &mut want] {
            v["robot"].as_object_mut().unwrap().remove("urdf");
        }
        assert_eq!(file, want, "regenerate deploy/params/interrupted.json");
    }
}
