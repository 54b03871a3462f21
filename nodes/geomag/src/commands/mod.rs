//! The file commands: each module holds one command's flags and the function `cli.rs`
//! dispatches it to.
//!
//! - [`convert`]: `geomag convert`, IAGA-2002 ⇄ ImagCDF.
//! - [`di`]: `geomag di`, DI-flux reading files evaluated into `readings.json` and `spots.csv`.
//! - [`minute`]: `geomag minute`, INTERMAGNET one-minute values of 1-s files.
//! - [`export`]: `geomag export`, a recording as JSON MCAP, CSV or IAGA-2002.
//! - [`inspect`]: `geomag inspect`, what a recording holds.
//! - [`compare`]: `geomag compare`, two publications compared per day and month.
//! - [`status`]: `geomag status`, the calibration nodes of a deployment and their stations.

pub mod compare;
pub mod convert;
pub mod di;
pub mod export;
pub mod inspect;
pub mod minute;
pub mod status;
