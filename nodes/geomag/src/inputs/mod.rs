//! The inputs: the files a node, a job or a command reads, and the simulator.
//!
//! - [`sources`]: where the variometer and absolute nodes' samples and spots come from.
//! - [`files`]: a file's text, the files an input names, the rows a reader did not keep.
//! - [`variometer`]: variometer records from IAGA-2002 and CSV files.
//! - [`spots`]: spots from spot CSVs, and the pier corrections of DI readings' spots.
//! - [`readings`]: DI-flux reading files made into readings and evaluated.

pub mod files;
pub mod readings;
pub mod sources;
pub mod spots;
pub mod variometer;
