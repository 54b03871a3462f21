//! End-to-end tests of the geomag pipeline live in `tests/tests/`: one binary, one module per
//! area, helpers in `util.rs`.
