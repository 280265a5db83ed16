//! Component parameters: one typed file shared by the four peers, so their
//! rates (and hence the lockstep schedule) always agree. Every field has a
//! documented default; unknown fields are refused; `validate` names the bad
//! field.

use std::path::{Path, PathBuf};

use dtp_interfaces::{Disturbance, Goal};
use serde::{Deserialize, Serialize};

/// Rates and lockstep timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timing {
    /// Simulator (and controller) step, s. Default 0.001 (1 kHz). Must equal `sim.dt`.
    pub dt: f64,
    /// Target-selector rate, Hz. Default 320 (paper, Sec. V).
    pub selector_hz: f64,
    /// MPC rate f_MPC, Hz. Default 5 (paper, Sec. V).
    pub planner_hz: f64,
    /// Lockstep only: simulated computation time of one MPC run, s. The
    /// horizon of a run at `t` reaches the selector at the first selector
    /// tick at or after `t + planner_latency`, and the planner records this
    /// value as its computation time (eq. 15). Default 0.
    pub planner_latency: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            dt: 0.001,
            selector_hz: 320.0,
            planner_hz: 5.0,
            planner_latency: 0.0,
        }
    }
}

/// Which robot the controller and the sim load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSpec {
    /// URDF file; relative paths are tried from the working directory, then
    /// from the repository root. Default `urdf/dtp_arm6.urdf`.
    pub urdf: PathBuf,
    /// Default `base_link`.
    pub base: String,
    /// Default `tool0`.
    pub tip: String,
}

impl Default for RobotSpec {
    fn default() -> Self {
        RobotSpec {
            urdf: PathBuf::from(dtp_robot::arm6::URDF_PATH),
            base: dtp_robot::arm6::BASE_LINK.into(),
            tip: dtp_robot::arm6::TIP_LINK.into(),
        }
    }
}

impl RobotSpec {
    pub fn load(&self) -> Result<dtp_robot::RobotModel, String> {
        let path = if self.urdf.is_relative() && !self.urdf.exists() {
            let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
            root.join(&self.urdf)
        } else {
            self.urdf.clone()
        };
        dtp_robot::RobotModel::from_urdf_file(&path, &self.base, &self.tip)
            .map_err(|e| format!("robot.urdf {}: {e}", path.display()))
    }
}

/// A goal the planner adopts at the first step at or after `t` (scripted
/// runs; people send goals with `dtp goal`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledGoal {
    pub t: f64,
    pub target: [f64; 3],
    pub duration: f64,
    /// `target` is an offset from the first measured EE position (as a
    /// scenario's `target_offset`). Default false.
    #[serde(default)]
    pub relative: bool,
}

impl ScheduledGoal {
    /// The goal, with a relative target resolved against `start`.
    pub fn goal(&self, start: [f64; 3]) -> Goal {
        let mut target = self.target;
        if self.relative {
            for (t, s) in target.iter_mut().zip(start) {
                *t += s;
            }
        }
        Goal {
            target,
            duration: self.duration,
        }
    }
}

/// Everything the peers are parameterised by.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    pub timing: Timing,
    pub planner: dtp_planner::PlannerConfig,
    pub selector: dtp_selector::SelectorConfig,
    pub controller: dtp_controller::ControllerConfig,
    /// Simulator settings; `q0` empty = the arm's home pose.
    pub sim: dtp_sim::SimConfig,
    pub robot: RobotSpec,
    /// Goals adopted by the planner at given times.
    pub goals: Vec<ScheduledGoal>,
    /// Disturbances the simulator applies (times on the active clock).
    pub disturbances: Vec<Disturbance>,
}

impl Params {
    /// Reads a toml (`.toml`) or json5 (anything else) file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("--params {}: {e}", path.display()))?;
        let p: Params = if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| format!("--params {}: {e}", path.display()))?
        } else {
            json5::from_str(&text).map_err(|e| format!("--params {}: {e}", path.display()))?
        };
        p.validate()?;
        Ok(p)
    }

    /// Loads `path` or returns the defaults.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, String> {
        match path {
            Some(p) => Params::load(p),
            None => Ok(Params::default()),
        }
    }

    /// Checks the fields; the error names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        let t = &self.timing;
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name}: must be a finite number > 0 (got {v})"))
            }
        };
        pos("timing.dt", t.dt)?;
        pos("timing.selector_hz", t.selector_hz)?;
        pos("timing.planner_hz", t.planner_hz)?;
        if t.selector_hz * t.dt > 1.0 + 1e-9 {
            return Err(format!(
                "timing.selector_hz: {} Hz is faster than the simulator step 1/dt",
                t.selector_hz
            ));
        }
        if t.planner_hz * t.dt > 1.0 + 1e-9 {
            return Err(format!(
                "timing.planner_hz: {} Hz is faster than the simulator step 1/dt",
                t.planner_hz
            ));
        }
        if !(t.planner_latency.is_finite() && t.planner_latency >= 0.0) {
            return Err(format!(
                "timing.planner_latency: must be a finite number >= 0 (got {})",
                t.planner_latency
            ));
        }
        if (self.sim.dt - t.dt).abs() > 1e-12 {
            return Err(format!(
                "timing.dt: {} differs from sim.dt {}",
                t.dt, self.sim.dt
            ));
        }
        self.planner
            .validate()
            .map_err(|e| format!("planner: {e}"))?;
        self.selector
            .validate()
            .map_err(|e| format!("selector: {e}"))?;
        self.controller
            .validate()
            .map_err(|e| format!("controller: {e}"))?;
        for (i, g) in self.goals.iter().enumerate() {
            if !g.t.is_finite() || g.target.iter().any(|v| !v.is_finite()) {
                return Err(format!("goals[{i}]: t and target must be finite"));
            }
            if !(g.duration.is_finite() && g.duration > 0.0) {
                return Err(format!("goals[{i}].duration: must be a finite number > 0"));
            }
        }
        for (i, d) in self.disturbances.iter().enumerate() {
            dtp_interfaces::Message::check(d).map_err(|e| format!("disturbances[{i}].{e}"))?;
        }
        Ok(())
    }

    /// The lockstep schedule of these rates.
    pub fn schedule(&self) -> super::schedule::Schedule {
        super::schedule::Schedule::new(&self.timing)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let p = Params::default();
        p.validate().unwrap();
        let text = serde_json::to_string(&p).unwrap();
        let back: Params = json5::from_str(&text).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn unknown_and_bad_fields_are_named() {
        let e = json5::from_str::<Params>("{timing: {dt: 0.001, selectr_hz: 3}}").unwrap_err();
        assert!(e.to_string().contains("selectr_hz"), "{e}");
        let p: Params = json5::from_str("{timing: {selector_hz: -1}}").unwrap();
        assert!(p.validate().unwrap_err().starts_with("timing.selector_hz"));
        let p: Params = toml::from_str("[timing]\ndt = 0.002\n").unwrap();
        assert!(p.validate().unwrap_err().starts_with("timing.dt"));
        let p: Params =
            json5::from_str("{goals: [{t: 0, target: [0.4, 0, 0.5], duration: 0}]}").unwrap();
        assert!(p.validate().unwrap_err().starts_with("goals[0].duration"));
    }
}
