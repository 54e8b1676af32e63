//! The toy: a small cube that rests on a surface or is held by the gripper.

use nalgebra::Point3;

use crate::geom::Iso;

pub const HALF_SIZE: f32 = 0.025;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToyState {
    /// Resting on the cabinet top.
    OnCabinet,
    /// In the top drawer, `offset_x` from its front face (it moves with the drawer).
    InDrawer { offset_x: f32, y: f32 },
    /// Held by the gripper at a fixed offset in the end-effector frame.
    Held { in_ee: Iso },
    /// Fell to the floor: the task cannot succeed any more.
    OnFloor,
}

#[derive(Debug, Clone, Copy)]
pub struct Toy {
    pub position: Point3<f32>,
    pub yaw: f32,
    pub state: ToyState,
}
