//! What the nodes share besides their common shell in [`crate::node`]: no node of its own.
//!
//! - [`feeder`]: publishing input records, paced by data time or as fast as the bus accepts.
//! - [`follow`], [`follow_spots`]: `variometer --follow` and `absolute --follow`, a logger's
//!   growing files published as they are written; `wake`: what wakes a follower.
//! - [`gaps`]: losses the bus could not recover, as `gap` alerts (calibrate and record).
//! - `status`: the periodic status line of a source node.

pub mod feeder;
pub mod follow;
pub mod follow_spots;
pub mod gaps;
pub(super) mod status;
mod wake;
