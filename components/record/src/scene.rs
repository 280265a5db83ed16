//! What Foxglove's 3D panel draws of a run, from the traffic: a
//! `foxglove.FrameTransforms` with every link frame of the arm (forward
//! kinematics of the joint states with [`dtp_robot`], on the URDF the run
//! used) and a `foxglove.SceneUpdate` with
//! - `arm`: a cylinder between consecutive joint frames and a box at each
//!   joint (simple link geometry, grey);
//! - `tip`: the actual tip position, green — red while the interaction force
//!   of the joint state is non-zero (the arm is held or pushed);
//! - `reference`: the selector's reference position, blue;
//! - `horizon`: the newest predictive horizon's positions as a line strip,
//!   orange.
//!
//! Everything is drawn in the base link's frame. One scene per `1/hz` of
//! the system's time (the joint states' `t`), not per joint state: 1 kHz of
//! scenes would triple a recording for no visible gain.

use dtp_interfaces::{Horizon, Msg};
use dtp_robot::na::{Isometry3, UnitQuaternion, Vector3 as NaVec3};
use dtp_robot::{RobotData, RobotError, RobotModel};

use crate::foxglove::*;

/// Default rate of scene messages, Hz of the system's time.
pub const DEFAULT_HZ: f64 = 50.0;

const GREY: Color = Color::rgba(0.6, 0.62, 0.66, 1.0);
const JOINT: Color = Color::rgba(0.25, 0.3, 0.4, 1.0);
const FREE: Color = Color::rgba(0.1, 0.8, 0.2, 1.0);
const HELD: Color = Color::rgba(0.9, 0.1, 0.1, 1.0);
const REFERENCE: Color = Color::rgba(0.1, 0.4, 1.0, 0.8);
const HORIZON: Color = Color::rgba(1.0, 0.55, 0.0, 1.0);

/// One frame of the chain: the link, and the sub-chain base → link whose
/// tip pose is the link's pose (its joints are the first `dof` of `q`).
struct Frame {
    link: String,
    model: RobotModel,
    data: RobotData,
}

/// Builds scenes from messages (see the module doc).
pub struct Scene {
    base: String,
    frames: Vec<Frame>,
    period: f64,
    next_t: Option<f64>,
    reference: Option<[f64; 3]>,
    horizon: Vec<Vector3>,
}

/// The two scene messages of one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFrame {
    /// The joint state's time, s (the messages' publish time).
    pub t: f64,
    pub transforms: FrameTransforms,
    pub update: SceneUpdate,
}

impl Scene {
    /// The scene of the chain `base` → `tip` of `urdf`, one frame per
    /// `1/hz` s of the system's time.
    pub fn new(urdf: &str, base: &str, tip: &str, hz: f64) -> Result<Scene, RobotError> {
        let full = RobotModel::from_urdf_str(urdf, base, tip)?;
        let mut frames = Vec::new();
        for link in full.link_names() {
            if link == tip {
                continue;
            }
            let model = RobotModel::from_urdf_str(urdf, base, link)?;
            frames.push(Frame {
                link: link.clone(),
                data: model.new_data(),
                model,
            });
        }
        frames.push(Frame {
            link: tip.to_string(),
            data: full.new_data(),
            model: full,
        });
        Ok(Scene {
            base: base.to_string(),
            frames,
            period: if hz > 0.0 { 1.0 / hz } else { f64::INFINITY },
            next_t: None,
            reference: None,
            horizon: Vec::new(),
        })
    }

    /// The frames (link names) the transforms carry, base to tip.
    pub fn links(&self) -> Vec<&str> {
        self.frames.iter().map(|f| f.link.as_str()).collect()
    }

    /// Takes one message received at `stamp_ns` (the timeline's time); a
    /// joint state due for a scene yields it.
    pub fn update(&mut self, m: &Msg, stamp_ns: u64) -> Option<SceneFrame> {
        match m {
            Msg::Reference(r) => self.reference = Some(r.position),
            Msg::Horizon(h) => self.horizon = horizon_points(h),
            Msg::JointState(js) => {
                let due = self.next_t.is_none_or(|n| js.t >= n - 1e-9);
                if due && self.period.is_finite() {
                    let next = self.next_t.unwrap_or(js.t);
                    // Stay on the grid of the first joint state (skip ahead
                    // after a gap, never emit two scenes for one instant).
                    let mut n = next + self.period;
                    while n <= js.t + 1e-9 {
                        n += self.period;
                    }
                    self.next_t = Some(n);
                    let held = js.interaction_force.iter().any(|f| *f != 0.0);
                    return self.frame(js.t, &js.q, held, Time::from_nanos(stamp_ns));
                }
            }
            _ => {}
        }
        None
    }

    /// World poses of every frame at `q`; `None` if `q` does not fit.
    pub fn poses(&mut self, q: &[f64]) -> Option<Vec<Isometry3<f64>>> {
        let mut out = Vec::with_capacity(self.frames.len());
        for f in &mut self.frames {
            let n = f.model.dof();
            let qi = q.get(..n)?;
            out.push(f.model.tip_pose(&mut f.data, qi).ok()?);
        }
        Some(out)
    }

    fn frame(&mut self, t: f64, q: &[f64], held: bool, ts: Time) -> Option<SceneFrame> {
        let world = self.poses(q)?;
        let mut transforms = FrameTransforms::default();
        let mut parent = Isometry3::identity();
        let mut parent_id = self.base.clone();
        for (f, w) in self.frames.iter().zip(&world) {
            let rel = parent.inverse() * w;
            transforms.transforms.push(FrameTransform {
                timestamp: ts,
                parent_frame_id: parent_id.clone(),
                child_frame_id: f.link.clone(),
                translation: vec3(&rel.translation.vector),
                rotation: quat(&rel.rotation),
            });
            parent = *w;
            parent_id.clone_from(&f.link);
        }

        let mut arm = SceneEntity::new(ts, &self.base, "arm");
        let mut points = vec![NaVec3::zeros()];
        points.extend(world.iter().map(|w| w.translation.vector));
        let n = points.len();
        for (i, pair) in points.windows(2).enumerate() {
            let d = pair[1] - pair[0];
            let len = d.norm();
            if len < 1e-4 {
                continue;
            }
            // Thinner toward the tip, as an arm is.
            let dia = 0.09 - 0.04 * i as f64 / n.max(2) as f64;
            arm.cylinders.push(CylinderPrimitive {
                pose: Pose {
                    position: vec3(&((pair[0] + pair[1]) * 0.5)),
                    orientation: quat(&z_to(&d)),
                },
                size: Vector3 {
                    x: dia,
                    y: dia,
                    z: len,
                },
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: GREY,
            });
        }
        for w in &world[..world.len().saturating_sub(1)] {
            arm.cubes.push(CubePrimitive {
                pose: Pose {
                    position: vec3(&w.translation.vector),
                    orientation: quat(&w.rotation),
                },
                size: [0.1, 0.1, 0.1].into(),
                color: JOINT,
            });
        }
        let mut tip = SceneEntity::new(ts, &self.base, "tip");
        let tip_pos = world.last().map(|w| w.translation.vector)?;
        tip.spheres
            .push(sphere(vec3(&tip_pos), 0.05, if held { HELD } else { FREE }));
        tip.metadata.push(KeyValuePair {
            key: "held".into(),
            value: held.to_string(),
        });
        let mut entities = vec![arm, tip];
        if let Some(r) = self.reference {
            let mut e = SceneEntity::new(ts, &self.base, "reference");
            e.spheres.push(sphere(r.into(), 0.035, REFERENCE));
            entities.push(e);
        }
        if !self.horizon.is_empty() {
            let mut e = SceneEntity::new(ts, &self.base, "horizon");
            e.lines.push(LinePrimitive {
                kind: LINE_STRIP,
                pose: Pose::default(),
                thickness: 3.0,
                scale_invariant: true,
                points: self.horizon.clone(),
                color: HORIZON,
                colors: Vec::new(),
                indices: Vec::new(),
            });
            entities.push(e);
        }
        Some(SceneFrame {
            t,
            transforms,
            update: SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
        })
    }
}

fn sphere(at: Vector3, d: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Pose {
            position: at,
            orientation: Quaternion::default(),
        },
        size: [d, d, d].into(),
        color,
    }
}

fn horizon_points(h: &Horizon) -> Vec<Vector3> {
    h.x.iter().map(|x| [x[0], x[3], x[6]].into()).collect()
}

fn vec3(v: &NaVec3<f64>) -> Vector3 {
    Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quat(q: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// The rotation taking the z axis onto `d` (a cylinder's axis).
fn z_to(d: &NaVec3<f64>) -> UnitQuaternion<f64> {
    let z = NaVec3::z();
    UnitQuaternion::rotation_between(&z, d).unwrap_or_else(|| {
        // Opposite to z: half a turn about x.
        UnitQuaternion::from_axis_angle(&NaVec3::x_axis(), std::f64::consts::PI)
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dtp_interfaces::JointState;
    use dtp_robot::arm6;

    fn js(t: f64, q: &[f64], f: [f64; 3]) -> Msg {
        Msg::JointState(JointState {
            t,
            seq: 0,
            q: q.to_vec().into(),
            qd: vec![0.0; q.len()].into(),
            tau: vec![].into(),
            interaction_force: f,
            interaction_torque: [0.0; 3],
        })
    }

    /// Composing the published transforms from the base gives the tip pose
    /// of dtp_robot's own forward kinematics.
    #[test]
    fn transforms_compose_to_the_tip_pose() {
        let mut s = Scene::new(arm6::URDF, arm6::BASE_LINK, arm6::TIP_LINK, 50.0).unwrap();
        let q = [0.3, -1.2, 1.7, -2.0, -1.4, 0.5];
        let f = s.update(&js(0.0, &q, [0.0; 3]), 7).unwrap();
        let mut w = Isometry3::<f64>::identity();
        for t in &f.transforms.transforms {
            let tr =
                dtp_robot::na::Translation3::new(t.translation.x, t.translation.y, t.translation.z);
            let r = UnitQuaternion::from_quaternion(dtp_robot::na::Quaternion::new(
                t.rotation.w,
                t.rotation.x,
                t.rotation.y,
                t.rotation.z,
            ));
            w *= Isometry3::from_parts(tr, r);
        }
        let model = arm6::load().unwrap();
        let mut d = model.new_data();
        let tip = model.tip_pose(&mut d, &q).unwrap();
        assert!((w.translation.vector - tip.translation.vector).norm() < 1e-12);
        assert!(w.rotation.angle_to(&tip.rotation) < 1e-9);
        assert_eq!(f.transforms.transforms[0].parent_frame_id, arm6::BASE_LINK);
        assert_eq!(
            f.transforms.transforms.last().unwrap().child_frame_id,
            arm6::TIP_LINK
        );
        // The tip sphere is at the tip.
        let tip_e = &f.update.entities[1];
        let p = tip_e.spheres[0].pose.position;
        assert!((p.x - tip.translation.x).abs() < 1e-12);
        assert_eq!(tip_e.spheres[0].color, FREE);
        assert!(!f.update.entities[0].cylinders.is_empty());
    }

    #[test]
    fn one_scene_per_period_and_red_while_held() {
        let mut s = Scene::new(arm6::URDF, arm6::BASE_LINK, arm6::TIP_LINK, 50.0).unwrap();
        let q = arm6::HOME_Q;
        let mut n = 0;
        let mut held = 0;
        for k in 0..=1000 {
            let t = k as f64 * 1e-3;
            let f = if (0.5..0.7).contains(&t) {
                [1.0, 0.0, 0.0]
            } else {
                [0.0; 3]
            };
            if let Some(fr) = s.update(&js(t, &q, f), k) {
                n += 1;
                if fr.update.entities[1].spheres[0].color == HELD {
                    held += 1;
                }
            }
        }
        assert_eq!(n, 51, "0, 0.02, …, 1.0 s");
        assert_eq!(held, 10);
    }
}
