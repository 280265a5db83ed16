//! The in-process runner: planner, selector and a plant stepped together in
//! simulated time. Time is kept in whole microseconds so every run is
//! reproducible bit for bit; the planner's computation time is the scenario's
//! fixed `planner_delay`.
//!
//! At each instant, in this order: horizons whose computation has finished
//! are handed to the selector; the selector ticks (320 Hz); the goal is
//! submitted when due; the planner runs (5 Hz) on the state and lock report of
//! that instant, its horizon released `planner_delay` later; the plant steps
//! (1 kHz) towards the newest reference.

use std::collections::VecDeque;

use dtp_controller::{Controller, ControllerConfig};
use dtp_interfaces::{Disturbance, DisturbanceKind, EeState, Goal, Reference};
use dtp_planner::{PlanStatus, Planner};
use dtp_robot::arm6;
use dtp_selector::Selector;
use dtp_sim::{Sim, SimConfig};

use super::report::{HorizonRecord, PlanRun, Trace, TraceRow};
use super::spec::{PlantKind, PointMassConfig, Scenario};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("scenario: {0}")]
    Scenario(#[from] super::spec::ScenarioError),
    #[error("planner: {0}")]
    Planner(#[from] dtp_planner::PlannerError),
    #[error("selector: {0}")]
    Selector(#[from] dtp_selector::SelectorError),
    #[error("goal rejected: {0}")]
    Goal(#[from] dtp_planner::GoalRejection),
    #[error("plant: {0}")]
    Plant(String),
}

/// What the runner needs from a plant (point mass or arm + controller).
pub trait Plant {
    /// Advances one step of `dt` from time `t` tracking `reference`.
    fn step(&mut self, t: f64, reference: &Reference) -> Result<(), RunError>;
    /// Measured end-effector state.
    fn ee_state(&self) -> EeState;
    /// Force between the end-effector and whatever holds or pushes it, N.
    fn interaction_force(&self) -> [f64; 3];
}

/// A point mass under the Cartesian impedance force K(p_ref − p) + D(v_ref − v).
/// A *hold* clamps it where it is; a *push* adds a force.
#[derive(Debug, Clone)]
pub struct PointMass {
    cfg: PointMassConfig,
    damping: f64,
    dt: f64,
    t: f64,
    p: [f64; 3],
    v: [f64; 3],
    a: [f64; 3],
    force: [f64; 3],
    disturbances: Vec<Disturbance>,
    held_at: Vec<Option<[f64; 3]>>,
}

impl PointMass {
    pub fn new(cfg: PointMassConfig, dt: f64, p0: [f64; 3], disturbances: &[Disturbance]) -> Self {
        PointMass {
            cfg,
            damping: 2.0 * cfg.damping_ratio * (cfg.stiffness * cfg.mass).sqrt(),
            dt,
            t: 0.0,
            p: p0,
            v: [0.0; 3],
            a: [0.0; 3],
            force: [0.0; 3],
            disturbances: disturbances.to_vec(),
            held_at: vec![None; disturbances.len()],
        }
    }

    fn impedance(&self, r: &Reference, p: f64, v: f64, ax: usize) -> f64 {
        self.cfg.stiffness * (r.position[ax] - p) + self.damping * (r.velocity[ax] - v)
    }
}

impl Plant for PointMass {
    fn step(&mut self, t: f64, r: &Reference) -> Result<(), RunError> {
        let mut hold = None;
        let mut push = [0.0; 3];
        for (k, d) in self.disturbances.iter().enumerate() {
            let active = t >= d.t_start && t < d.t_end;
            match d.kind {
                DisturbanceKind::Hold { .. } => {
                    if active {
                        hold = Some(*self.held_at[k].get_or_insert(self.p));
                    } else {
                        self.held_at[k] = None;
                    }
                }
                DisturbanceKind::Push { force, ramp } if active => {
                    let s = if ramp > 0.0 {
                        ((t - d.t_start) / ramp).min(1.0)
                    } else {
                        1.0
                    };
                    for ax in 0..3 {
                        push[ax] += s * force[ax];
                    }
                }
                DisturbanceKind::Push { .. } => {}
            }
        }
        if let Some(ph) = hold {
            // Clamped: the holder takes the whole impedance force.
            self.p = ph;
            self.v = [0.0; 3];
            self.a = [0.0; 3];
            for ax in 0..3 {
                self.force[ax] = self.impedance(r, ph[ax], 0.0, ax) + push[ax];
            }
        } else {
            // RK4 with the reference held over the step (it changes at the
            // selector's ticks only).
            let m = self.cfg.mass;
            let (k, d) = (self.cfg.stiffness, self.damping);
            for ax in 0..3 {
                let (pr, vr, fp) = (r.position[ax], r.velocity[ax], push[ax]);
                let f = |p: f64, v: f64| (k * (pr - p) + d * (vr - v) + fp) / m;
                let (p, v, h) = (self.p[ax], self.v[ax], self.dt);
                let (k1p, k1v) = (v, f(p, v));
                let (k2p, k2v) = (v + 0.5 * h * k1v, f(p + 0.5 * h * k1p, v + 0.5 * h * k1v));
                let (k3p, k3v) = (v + 0.5 * h * k2v, f(p + 0.5 * h * k2p, v + 0.5 * h * k2v));
                let (k4p, k4v) = (v + h * k3v, f(p + h * k3p, v + h * k3v));
                self.p[ax] = p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
                self.v[ax] = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
                self.a[ax] = f(self.p[ax], self.v[ax]);
            }
            // A push is applied by someone: report it as the interaction.
            self.force = push;
        }
        self.t = t + self.dt;
        Ok(())
    }

    fn ee_state(&self) -> EeState {
        EeState {
            t: self.t,
            position: self.p,
            velocity: self.v,
            acceleration: self.a,
            quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }

    fn interaction_force(&self) -> [f64; 3] {
        self.force
    }
}

/// The URDF arm simulator driven by the Cartesian impedance controller.
pub struct ArmPlant {
    sim: Sim,
    controller: Controller,
    tau: Vec<f64>,
    ee: EeState,
}

impl ArmPlant {
    /// The shipped arm at its home configuration.
    pub fn new(dt: f64, disturbances: &[Disturbance]) -> Result<Self, RunError> {
        let model = arm6::load().map_err(|e| RunError::Plant(e.to_string()))?;
        let cfg = SimConfig {
            dt,
            ..SimConfig::with_q0(&arm6::HOME_Q)
        };
        let mut sim = Sim::new(&cfg, model.clone()).map_err(|e| RunError::Plant(e.to_string()))?;
        sim.set_disturbances(disturbances)
            .map_err(|e| RunError::Plant(e.to_string()))?;
        let mut controller = Controller::new(&ControllerConfig::default(), model)
            .map_err(|e| RunError::Plant(e.to_string()))?;
        let ee = controller
            .measure(sim.state())
            .map_err(|e| RunError::Plant(e.to_string()))?;
        let dof = sim.model().dof();
        Ok(ArmPlant {
            sim,
            controller,
            tau: vec![0.0; dof],
            ee,
        })
    }
}

impl Plant for ArmPlant {
    fn step(&mut self, _t: f64, r: &Reference) -> Result<(), RunError> {
        self.ee = self
            .controller
            .step(self.sim.state(), r, &mut self.tau)
            .map_err(|e| RunError::Plant(e.to_string()))?;
        self.sim
            .step(&self.tau)
            .map_err(|e| RunError::Plant(e.to_string()))?;
        Ok(())
    }

    fn ee_state(&self) -> EeState {
        self.ee
    }

    fn interaction_force(&self) -> [f64; 3] {
        self.sim.state().interaction_force
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

fn period_us(hz: f64) -> u64 {
    (1e6 / hz).round() as u64
}

/// Builds the plant a scenario asks for.
pub fn make_plant(sc: &Scenario, kind: PlantKind) -> Result<Box<dyn Plant>, RunError> {
    let dt = 1.0 / sc.rates.sim_hz;
    Ok(match kind {
        PlantKind::PointMass => Box::new(PointMass::new(
            sc.point_mass,
            dt,
            [0.0; 3],
            &sc.disturbances,
        )),
        PlantKind::Arm => Box::new(ArmPlant::new(dt, &sc.disturbances)?),
    })
}

/// Runs a scenario in simulated time. `progress` is called about once per
/// simulated second with the current time.
pub fn run(
    sc: &Scenario,
    kind: PlantKind,
    mut progress: impl FnMut(f64),
) -> Result<Trace, RunError> {
    sc.validate()?;
    let mut plant = make_plant(sc, kind)?;
    let pcfg = sc.effective_planner();
    let mut planner = Planner::new(&pcfg)?;
    let mut selector = Selector::new(&sc.effective_selector(), pcfg.n + 1)?;

    let sim_us = period_us(sc.rates.sim_hz);
    let sel_us = period_us(sc.rates.selector_hz);
    let mpc_us = period_us(sc.rates.mpc_hz);
    let delay_us = (sc.planner_delay * 1e6).round() as u64;
    let goal_us = (sc.goal_time * 1e6).round() as u64;
    let mut tick = gcd(gcd(sim_us, sel_us), mpc_us);
    if delay_us > 0 {
        tick = gcd(tick, delay_us);
    }
    if goal_us > 0 {
        tick = gcd(tick, goal_us);
    }
    let end_us = (sc.run_time * 1e6).round() as u64;

    let start = plant.ee_state().position;
    let target = [
        start[0] + sc.target_offset[0],
        start[1] + sc.target_offset[1],
        start[2] + sc.target_offset[2],
    ];
    let mut trace = Trace::new(sc, kind, start, target);
    let mut pending: VecDeque<(u64, dtp_interfaces::Horizon)> = VecDeque::new();
    let mut reference: Option<Reference> = None;
    let mut goal_sent = false;
    let mut next_progress = 0u64;

    let mut t_us = 0u64;
    while t_us <= end_us {
        let t = t_us as f64 * 1e-6;
        while pending.front().is_some_and(|(release, _)| *release <= t_us) {
            if let Some((_, h)) = pending.pop_front() {
                selector.set_horizon(&h)?;
                trace.horizons.push(HorizonRecord {
                    t_release: t,
                    horizon: h,
                });
            }
        }
        if t_us % sel_us == 0 {
            let ee = plant.ee_state();
            let r = selector.step(t, &ee);
            trace
                .rows
                .push(TraceRow::new(&r, &ee, plant.interaction_force()));
            reference = Some(r);
        }
        if !goal_sent && t_us >= goal_us {
            let goal = Goal {
                target,
                duration: sc.duration,
            };
            planner.set_goal(t, &goal, &plant.ee_state())?;
            goal_sent = true;
        }
        if goal_sent && t_us % mpc_us == 0 {
            let ee = plant.ee_state();
            let step = planner.plan(t, &ee, &selector.lock_state());
            let solved = !matches!(step.status, PlanStatus::Idle | PlanStatus::Finishing);
            if solved {
                planner.record_computation_time(sc.planner_delay);
            }
            trace.runs.push(PlanRun {
                t,
                status: step.status,
                locked: step.locked,
                estimated_ct: step.estimated_ct,
                measured_ct: if solved { Some(sc.planner_delay) } else { None },
                t_cum_used: step.t_cum_used,
            });
            if let Some(h) = step.horizon {
                pending.push_back((t_us + delay_us, h));
            }
        }
        if t_us % sim_us == 0 {
            if let Some(r) = &reference {
                plant.step(t, r)?;
            }
        }
        if t_us >= next_progress {
            progress(t);
            next_progress += 1_000_000;
        }
        t_us += tick;
    }
    Ok(trace)
}
