//! The inputs: the files a node, a job or a command reads, and the simulator.
//!
//! - [`sources`]: where the variometer and absolute nodes' samples and spots come from.
//! - [`files`]: a file's text, the files an input names, the rows a reader did not keep.
//! - [`format`]: the variometer record formats (IAGA-2002, CSV), each read as a whole file or
//!   as lines appended to a growing one.
//! - [`variometer`]: variometer records loaded from files, one or several as one series.
//! - [`spots`]: spots from spot CSVs, and the pier corrections of DI readings' spots.
//! - [`readings`]: DI-flux reading files made into readings and evaluated.

pub mod files;
pub mod format;
pub mod readings;
pub mod sources;
pub mod spots;
pub mod variometer;
