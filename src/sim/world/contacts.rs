//! What touches what: the contact queries the tasks' rubrics and experts read (forces between
//! parts, the gripper's pads on an object, any robot link on it), over rapier's narrow phase.

use rapier3d::prelude::*;

use super::{ObjectId, ROBOT, World};

/// Whether a contact pair is touching: a point within 1 mm, or one the solver pushed on (a fast
/// strike can be resolved entirely by speculative contacts, which rapier does not count as
/// "active").
fn touching(cp: &ContactPair) -> bool {
    cp.manifolds().iter().any(|m| m.contacts().iter().any(|p| p.dist <= 1e-3 || p.data.impulse > 0.0))
}

impl World {
    /// Total normal contact force (N) between part `part` of object `a` and any collider of
    /// object `b`, over the last physics step.
    pub fn contact_force(&self, a: ObjectId, part: usize, b: ObjectId) -> f64 {
        let dt = self.dt as f32;
        let (oa, ob) = (&self.objects[a.0], &self.objects[b.0]);
        let mut f = 0.0;
        for &(ca, k) in oa.colliders.iter().filter(|(_, k)| *k == part) {
            let _ = k;
            for &(cb, _) in &ob.colliders {
                if let Some(cp) = self.pw.narrow_phase.contact_pair(ca, cb) {
                    f += cp.manifolds().iter().flat_map(|m| m.contacts()).map(|p| (p.data.impulse / dt) as f64).sum::<f64>();
                }
            }
        }
        f
    }

    /// For each finger, whether one of its pads touches the object.
    pub fn pad_contacts(&self, id: ObjectId) -> Vec<bool> {
        self.pad_contacts_part(id, None)
    }

    /// For each finger, whether one of its pads touches the object (only part `part`, if given).
    pub fn pad_contacts_part(&self, id: ObjectId, part: Option<usize>) -> Vec<bool> {
        let obj = &self.objects[id.0];
        self.fingers
            .iter()
            .map(|f| {
                f.pads.iter().any(|&p| {
                    obj.colliders.iter().filter(|(_, k)| part.is_none_or(|q| q == *k)).any(|&(c, _)| {
                        self.pw.narrow_phase.contact_pair(p, c).is_some_and(touching)
                    })
                })
            })
            .collect()
    }

    /// Whether any robot link or finger touches any collider of the object.
    pub fn robot_touches(&self, id: ObjectId) -> bool {
        let obj = &self.objects[id.0];
        obj.colliders.iter().any(|&(c, _)| {
            self.pw.narrow_phase.contact_pairs_with(c).any(|cp| {
                let other = if cp.collider1 == c { cp.collider2 } else { cp.collider1 };
                touching(cp)
                    && self.pw.colliders.get(other).is_some_and(|o| o.collision_groups().memberships.contains(ROBOT))
            })
        })
    }

    /// Whether the robot touched the object at any physics step of the last control step.
    pub fn robot_touched(&self, id: ObjectId) -> bool {
        self.objects[id.0].touched
    }
}
