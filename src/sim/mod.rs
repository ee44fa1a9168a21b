//! The simulator: URDF loading, kinematics, the UR3e with its gripper, and the rapier world.

pub mod kinematics;
pub mod motion;
pub mod objects;
pub mod robot;
pub mod urdf;
pub mod variation;
pub mod view;
pub mod world;

pub use kinematics::{Chain, IkParams, IkSolution};
pub use robot::Robot;
pub use urdf::RobotModel;
pub use world::{ObjectId, World};
