//! Teleoperation of one side: the operator's input devices (keyboard, gamepad, timed scripts) and the session
//! that wires one into an agent's loop. Each side maps the events to its own goals ([`crate::side::TeleopMapping`]).

pub mod input;
pub mod operator;
pub mod session;
pub mod view;

pub use input::{open_input, Axis, ScriptInput, TeleopEvent, TeleopInput};
pub use session::TeleopSession;
