//! Core rows: selector tick, controller step, sim step, forward dynamics and
//! mass matrix, each call timed inside one closed loop of the shipped arm
//! (sim at 1 kHz, controller at 1 kHz, selector at 320 Hz on the paper's
//! free motion), so the states are the ones the peers see. The same states
//! go to Pinocchio (`pin.aba`, `pin.crba`) for the anchors. And the whole
//! arm scenario in one process ([`in_process`]), the four machines in
//! simulated time, as `dtp scenario interrupted` runs it.

use anyhow::Context;
use dtp_controller::Controller;
use dtp_interfaces::PeerId;
use dtp_interfaces::{
    Clock, Drops, Health, Horizon, HorizonKind, JointState, Msg, PeerState, TorqueCommand,
    STATE_DIM,
};
use dtp_params::Params;
use dtp_planner::cases::{self, N};
use dtp_planner::{HorizonSolver, Weights};
use dtp_robot::arm6;
use dtp_selector::Selector;
use dtp_sim::Sim;
use serde_json::{json, Value};

use super::stats::{Row, Stats};

/// What the loop measured, and the states for the anchors.
pub struct Measured {
    pub rows: Vec<Row>,
    /// `{q, qd, tau}` samples along the loop.
    pub states: Vec<Value>,
    /// dtp's ABA at `states[0]` (to check the anchor computes the same).
    pub aba_first: Vec<f64>,
    /// One message of each kind the loop exchanged, as the peers would
    /// publish them (for the codec rows).
    pub msgs: Vec<Msg>,
}

fn us_since(t: std::time::Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e6
}

/// Runs the loop for `steps` 1 ms steps.
pub fn measure(steps: usize) -> anyhow::Result<Measured> {
    let params = Params::default();
    let model = params.robot.load()?;
    let dof = model.dof();
    let mut sim = Sim::new(&params.sim_config(dof), model.clone())?;
    let mut ctl = Controller::new(&params.controller, model.clone())?;
    let mut sel = Selector::new(&params.selector_config()?, N + 1)?;
    let ee0 = ctl.measure(sim.state())?;
    // The paper's motion from where the arm is, as the planner's first horizon.
    let free = cases::case_set("free").context("the free case set")?;
    let mut solver = HorizonSolver::new(N, Weights::default(), free.limits)?;
    solver.solve(&free.problems[0])?;
    let x = solver
        .states()
        .iter()
        .map(|s| {
            let mut s = *s;
            for ax in 0..3 {
                s[3 * ax] += ee0.position[ax];
            }
            s
        })
        .collect::<Vec<[f64; STATE_DIM]>>();
    let horizon = Horizon {
        id: 1,
        goal_id: 1,
        kind: HorizonKind::Plan,
        t: solver.times().to_vec(),
        x,
        rotation: None,
    };
    sel.set_horizon(&horizon)?;

    let mut data = model.new_data();
    let (mut t_sel, mut t_ctl, mut t_sim, mut t_aba, mut t_crba) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut states = Vec::new();
    let mut aba_first = Vec::new();
    let mut tau = vec![0.0; dof];
    let mut ee = ee0;
    let mut reference = sel.step(0.0, &ee);
    let sel_dt = 1.0 / params.timing.selector_hz;
    let mut next_tick = 0.0;
    for k in 0..steps {
        let js: JointState = sim.state().clone();
        if js.t + 1e-9 >= next_tick {
            let t = std::time::Instant::now();
            reference = std::hint::black_box(sel.step(js.t, &ee));
            t_sel.push(us_since(t));
            next_tick += sel_dt;
        }
        let t = std::time::Instant::now();
        ee = std::hint::black_box(ctl.step(&js, &reference, &mut tau))?;
        t_ctl.push(us_since(t));

        let t = std::time::Instant::now();
        let qdd = model.forward_dynamics(&mut data, &js.q, &js.qd, &tau)?;
        t_aba.push(us_since(t));
        if k == 0 {
            aba_first = qdd.iter().copied().collect();
        }
        let t = std::time::Instant::now();
        std::hint::black_box(model.mass_matrix(&mut data, &js.q)?);
        t_crba.push(us_since(t));
        if k % (steps / 200).max(1) == 0 {
            states.push(json!({"q": js.q, "qd": js.qd, "tau": tau}));
        }

        let t = std::time::Instant::now();
        std::hint::black_box(sim.step(&tau))?;
        t_sim.push(us_since(t));
    }
    let js = sim.state().clone();
    let msgs = vec![
        Msg::Torque(TorqueCommand {
            t: js.t,
            seq: js.seq,
            tau: tau[..].into(),
        }),
        Msg::JointState(js.clone()),
        Msg::EeState(ee),
        Msg::Clock(Clock { t: js.t }),
        Msg::Reference(reference),
        Msg::Lock(sel.lock_state()),
        Msg::Horizon(horizon),
        Msg::Health(Health {
            t: js.t,
            peer: PeerId::Controller.name().into(),
            state: PeerState::default(),
            last_fault: None,
            faults: 0,
            dropped: Drops::default(),
            deadlines_missed: 0,
        }),
    ];
    let integrator = serde_json::to_value(params.sim_config(dof).integrator).unwrap_or_default();
    let rows = vec![
        Row::new(
            "selector.tick",
            "cores",
            "selector tick (interpolation, locking rule)",
        )
        .samples(t_sel),
        Row::new(
            "controller.step",
            "cores",
            "controller step (FK, J, M, Λ, double diagonalisation)",
        )
        .samples(t_ctl),
        Row::new("sim.step", "cores", "sim step (default integrator)")
            .samples(t_sim)
            .extra(json!({"integrator": integrator})),
        Row::new("robot.aba", "cores", "forward dynamics, ABA (dtp-robot)")
            .samples(t_aba)
            .vs("robot.aba.pinocchio"),
        Row::new("robot.crba", "cores", "mass matrix, CRBA (dtp-robot)")
            .samples(t_crba)
            .vs("robot.crba.pinocchio"),
    ];
    Ok(Measured {
        rows,
        states,
        aba_first,
        msgs,
    })
}

/// The anchors' part of the job: the embedded URDF (written to `dir`) and
/// the states.
pub fn job(dir: &std::path::Path, m: &Measured, calls: usize) -> anyhow::Result<Value> {
    let urdf = dir.join("arm6.urdf");
    std::fs::write(&urdf, arm6::URDF).with_context(|| urdf.display().to_string())?;
    Ok(json!({"urdf": urdf, "states": m.states, "dyn_calls": calls}))
}

/// Pinocchio's rows from the script's answer.
pub fn anchor_rows(m: &Measured, answer: Result<&Value, &str>) -> Vec<Row> {
    let mut out = Vec::new();
    for (f, what) in [
        ("aba", "forward dynamics, pin.aba"),
        ("crba", "mass matrix, pin.crba"),
    ] {
        let row = Row::new(
            format!("robot.{f}.pinocchio"),
            "cores",
            format!("{what} (Python)"),
        );
        out.push(match answer {
            Err(why) => row.skip(why),
            Ok(a) => {
                let p = &a["pinocchio"];
                if let Some(why) = p["skipped"].as_str() {
                    row.skip(why)
                } else {
                    let stats = serde_json::from_value(p[f].clone()).ok();
                    // How far Pinocchio's ABA is from dtp's at the first state.
                    let diff = p["aba_first"].as_array().map(|v| {
                        v.iter()
                            .zip(&m.aba_first)
                            .map(|(a, b)| (a.as_f64().unwrap_or(f64::NAN) - b).abs())
                            .fold(0.0, f64::max)
                    });
                    row.stats(stats, "Pinocchio answered no figure").extra(json!({
                        "version": p["version"],
                        "max_abs_qdd_difference_to_dtp": if f == "aba" { json!(diff) } else { Value::Null },
                    }))
                }
            }
        });
    }
    out
}

/// `interrupted` on the arm in one process, `runs` times: the wall time of
/// each run (what `dtp scenario` prints: the machines and the trace, not the
/// report), and the real-time factor at the median.
pub fn in_process(runs: usize) -> Row {
    let row = Row::new(
        "scenario.in_process",
        "cores",
        "in-process arm scenario (interrupted, 25 s simulated): wall time",
    )
    .unit("s");
    let Some(sc) = dtp_scenario::Scenario::builtin("interrupted") else {
        return row.skip("no built-in interrupted scenario");
    };
    let mut wall = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = std::time::Instant::now();
        if let Err(e) = dtp_scenario::run(&sc, dtp_scenario::PlantKind::Arm, |_| {}) {
            return row.skip(format!("the run failed: {e}"));
        }
        wall.push(t.elapsed().as_secs_f64());
    }
    let stats = Stats::of(wall);
    let factor = stats.map(|s| sc.run_time / s.p50);
    row.stats(stats, "no finite wall times").extra(json!({
        "simulated_s": sc.run_time,
        "real_time_factor_at_p50": factor,
    }))
}
