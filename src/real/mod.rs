//! The real UR3e over RTDE (issue 7, in progress): the wire format (`rtde`), the controller's
//! variable tables (`vars`), a client (`client`) and an emulated controller (`emulator`) that
//! speaks the protocol on loopback.

pub mod client;
pub mod emulator;
pub mod rtde;
pub mod safety;
pub mod script;
pub mod vars;
