//! The four peer machines built from one [`Params`]: the zenoh shells
//! (`dtp planner|selector|controller|sim`) and the in-process runner build
//! them here, so both run the same machines with the same settings.

use dtp_controller::peer::ControllerMachine;
use dtp_controller::{Controller, MomentumObserver};
use dtp_interfaces::{Machine, Manifest, PeerId, Service, TimeMode, Topic, Topology};
use dtp_planner::peer::PlannerMachine;
use dtp_planner::Planner;
use dtp_selector::peer::{SelectorMachine, SelectorSafety};
use dtp_selector::Selector;
use dtp_sim::peer::{SimMachine, SimPeerConfig};
use dtp_sim::Sim;

use crate::{Params, ParamsError};

/// Why a machine could not be built (a bad parameter, named).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BuildError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error("planner: {0}")]
    Planner(#[from] dtp_planner::PlannerError),
    #[error("selector: {0}")]
    Selector(#[from] dtp_selector::SelectorError),
    #[error("controller: {0}")]
    Controller(#[from] dtp_controller::ControllerError),
    #[error("sim: {0}")]
    Sim(#[from] dtp_sim::SimError),
    #[error("disturbances: {0}")]
    Disturbances(dtp_sim::SimError),
}

/// The planner machine for the robot's arm: it refuses targets out of the
/// arm's reach ([`dtp_robot::RobotModel::reach`]).
pub fn planner(p: &Params, mode: TimeMode) -> Result<PlannerMachine, BuildError> {
    let reach = p.robot.load()?.reach();
    let core = Planner::new(&p.planner)?.with_reach(reach.center, reach.radius);
    Ok(planner_machine(core, p, mode))
}

/// The planner machine for another plant than the robot's arm (the point
/// mass): no reach.
pub fn planner_without_arm(p: &Params, mode: TimeMode) -> Result<PlannerMachine, BuildError> {
    Ok(planner_machine(Planner::new(&p.planner)?, p, mode))
}

fn planner_machine(core: Planner, p: &Params, mode: TimeMode) -> PlannerMachine {
    PlannerMachine::new(core, &p.timing, mode, &p.goals, &p.safety.planner)
}

/// The selector machine, its thresholds resolved from forces with the
/// controller's stiffness ([`Params::selector_config`]).
pub fn selector(p: &Params, mode: TimeMode) -> Result<SelectorMachine, BuildError> {
    let core = Selector::new(&p.selector_config()?, p.planner.n + 1)?;
    let safety = SelectorSafety {
        resume_hold: p.safety.sim.resume_ramp,
        ..p.safety.selector
    };
    Ok(SelectorMachine::new(core, &p.timing, mode, &safety))
}

/// The controller machine with its contact observer ([`Params::observer`]),
/// both on the robot's (nominal) model.
pub fn controller(p: &Params, mode: TimeMode) -> Result<ControllerMachine, BuildError> {
    let model = p.robot.load()?;
    let observer = MomentumObserver::new(&p.observer_config(model.dof()), model.clone())?;
    let core = Controller::new(&p.controller, model)?;
    Ok(ControllerMachine::new(
        core,
        &p.timing,
        mode,
        &p.safety.controller,
        p.selector_config()?.d_max,
    )
    .with_observer(observer))
}

/// The simulator machine; `peer.mode` is the clock (its `safety` is taken
/// from the parameters).
pub fn sim(p: &Params, mut peer: SimPeerConfig) -> Result<SimMachine, BuildError> {
    peer.safety = p.safety.sim;
    let model = p.robot.load()?;
    let cfg = p.sim_config(model.dof());
    let mut core = Sim::new(&cfg, model)?;
    // Refuse a bad script now (bad input), not at start.
    core.set_disturbances(&p.disturbances)
        .map_err(BuildError::Disturbances)?;
    Ok(SimMachine::new(core, peer, &p.disturbances))
}

/// The four machines' manifests, in [`PeerId::ALL`]'s order, built with the
/// parameters `p` on clock `mode`: the one topology every table of who
/// publishes, subscribes, serves and asks what is derived from.
pub fn manifests(p: &Params, mode: TimeMode) -> Result<[Manifest; 4], BuildError> {
    let sim = SimPeerConfig {
        mode,
        ..SimPeerConfig::default()
    };
    Ok([
        planner(p, mode)?.manifest(),
        selector(p, mode)?.manifest(),
        controller(p, mode)?.manifest(),
        self::sim(p, sim)?.manifest(),
    ])
}

/// What a peer does on either clock with the default parameters: the
/// topics it publishes and subscribes, the services it serves and asks (each
/// the union of both clocks' manifests, in declaration order).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Role {
    pub publishes: Vec<Topic>,
    pub subscribes: Vec<Topic>,
    pub serves: Vec<Service>,
    pub asks: Vec<Service>,
}

/// The manifests on both clocks with the parameters `p`.
pub fn topology(p: &Params) -> Result<Topology, BuildError> {
    Ok(Topology {
        lockstep: manifests(p, TimeMode::Sim)?,
        wall: manifests(p, TimeMode::Wall)?,
    })
}

/// [`Role`] of every peer, in [`PeerId::ALL`]'s order.
pub fn roles() -> [(PeerId, Role); 4] {
    let t = topology(&Params::default()).expect("the default parameters build every machine");
    let mut roles = PeerId::ALL.map(|id| (id, Role::default()));
    for ms in [t.lockstep, t.wall] {
        for ((id, r), m) in roles.iter_mut().zip(ms) {
            debug_assert_eq!(*id, m.peer);
            union(&mut r.publishes, m.publishes);
            union(&mut r.subscribes, m.subscribes);
            union(&mut r.serves, m.serves);
            union(&mut r.asks, m.asks);
        }
    }
    roles
}

fn union<T: Copy + PartialEq>(into: &mut Vec<T>, from: &[T]) {
    for x in from {
        if !into.contains(x) {
            into.push(*x);
        }
    }
}
