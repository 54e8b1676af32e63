//! The room the tasks happen in: floor, walls, a cabinet with three drawers on prismatic rails, a toy.
//!
//! World frame: z up, x from the robot's start area towards the cabinet, y to the left. Lengths in metres.

pub mod cabinet;
pub mod toy;

pub use cabinet::{Cabinet, Drawer, DrawerId};
pub use toy::{Toy, ToyState};

/// Half side of the square room (floor spans [-ROOM_HALF, ROOM_HALF] in x and y).
pub const ROOM_HALF: f32 = 3.0;
pub const WALL_HEIGHT: f32 = 2.0;
