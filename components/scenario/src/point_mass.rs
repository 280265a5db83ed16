//! The point-mass test plant: a 5 kg mass under the Cartesian impedance
//! force `K(p_ref − p) + D(v_ref − v)`, as a peer machine that takes the
//! controller's and the simulator's place (references in, EE and joint
//! states out) on the lockstep schedule: EE state `k` is the state after `k`
//! steps, and step `k` uses the reference of the last selector tick at or
//! before `k·dt`, exactly as the arm's controller does. Its "joint state" is
//! the Cartesian state (q = position, q̇ = velocity) with the interaction
//! force. A *hold* clamps the mass where it is; a *push* adds a force. It
//! has no orientation of its own: it reports the reference's (tracked
//! exactly, so the selector never locks on the orientation).

// Index loops mirror the per-axis equations of the plant.
#![allow(clippy::needless_range_loop)]

use std::collections::BTreeMap;

use dtp_interfaces::schedule::us;
use dtp_interfaces::{
    Action, Disturbance, DisturbanceKind, EeState, Event, JointState, JointVec, Machine, Msg,
    Reference, Schedule, Timing, Topic,
};
use dtp_interfaces::{Manifest, PeerId};

use crate::spec::PointMassConfig;

/// The point mass and its integrator (RK4 with the reference held over the
/// step).
#[derive(Debug, Clone)]
pub struct PointMass {
    cfg: PointMassConfig,
    damping: f64,
    dt: f64,
    t: f64,
    seq: u64,
    p: [f64; 3],
    v: [f64; 3],
    a: [f64; 3],
    force: [f64; 3],
    /// Orientation and angular velocity: the last reference's.
    q: [f64; 4],
    w: [f64; 3],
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
            seq: 0,
            p: p0,
            v: [0.0; 3],
            a: [0.0; 3],
            force: [0.0; 3],
            q: [0.0, 0.0, 0.0, 1.0],
            w: [0.0; 3],
            disturbances: disturbances.to_vec(),
            held_at: vec![None; disturbances.len()],
        }
    }

    fn impedance(&self, r: &Reference, p: f64, v: f64, ax: usize) -> f64 {
        self.cfg.stiffness * (r.position[ax] - p) + self.damping * (r.velocity[ax] - v)
    }

    /// Advances one step from its time `t` tracking `r`.
    pub fn step(&mut self, r: &Reference) {
        let t = self.t;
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
        self.q = r.quaternion_xyzw;
        self.w = r.angular_velocity;
        self.seq += 1;
        self.t = self.seq as f64 * self.dt;
    }

    pub fn ee_state(&self) -> EeState {
        EeState {
            t: self.t,
            position: self.p,
            velocity: self.v,
            acceleration: self.a,
            quaternion_xyzw: self.q,
            angular_velocity: self.w,
            angular_acceleration: [0.0; 3],
            estimated_force: None,
        }
    }

    /// The Cartesian state as a joint state (with the interaction force).
    pub fn joint_state(&self) -> JointState {
        JointState {
            t: self.t,
            seq: self.seq,
            q: JointVec::from_slice(&self.p),
            qd: JointVec::from_slice(&self.v),
            tau: JointVec::new(),
            interaction_force: self.force,
            interaction_torque: [0.0; 3],
        }
    }
}

/// The point mass on the lockstep schedule (in-process only).
pub struct PointMassMachine {
    plant: PointMass,
    sched: Schedule,
    until: f64,
    refs: BTreeMap<u64, Reference>,
}

impl PointMassMachine {
    pub fn new(plant: PointMass, timing: &Timing, until: f64) -> Self {
        PointMassMachine {
            plant,
            sched: Schedule::new(timing),
            until,
            refs: BTreeMap::new(),
        }
    }

    fn publish(&self, out: &mut Vec<Action>) {
        out.push(Action::Publish(Msg::JointState(self.plant.joint_state())));
        out.push(Action::Publish(Msg::EeState(self.plant.ee_state())));
    }

    /// Steps while the reference of the current step is here.
    fn advance(&mut self, out: &mut Vec<Action>) {
        while self.plant.t < self.until - 1e-12 {
            let need = self.sched.reference_tick_of_step(self.plant.seq);
            let Some(r) = self.refs.get(&need).copied() else {
                return;
            };
            self.refs = self.refs.split_off(&need);
            self.plant.step(&r);
            self.publish(out);
        }
    }
}

impl Machine for PointMassMachine {
    /// In the sim's place (the plant), and the controller's (it answers the
    /// reference with the EE state).
    fn manifest(&self) -> Manifest {
        Manifest {
            peer: PeerId::Sim,
            subscribes: &[Topic::Reference],
            publishes: &[Topic::JointState, Topic::EeState],
            serves: &[],
            asks: &[],
            tick_period: None,
        }
    }

    fn handle(&mut self, _now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Start => self.publish(out),
            Event::Message(Msg::Reference(r)) => {
                self.refs.insert(us(r.t), r);
                self.advance(out);
            }
            _ => {}
        }
    }
}
