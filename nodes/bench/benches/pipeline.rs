//! The end-to-end figures: replay throughput, latency, memory and the `geomag correct` job,
//! each beside the raw zenoh ceiling measured in the same run and the target.
//!
//! `cargo bench -p geomag-bench --bench pipeline` measures at the sizes (30 days of
//! 1 Hz data, 1 000 stations, …); under `cargo test` it runs every figure once at small sizes.

use geomag_bench::figures::{self, Sizes};

fn main() {
    if geomag_bench::child::run_role_from_env() {
        return;
    }
    let bench = std::env::args().any(|a| a == "--bench");
    let sizes = if bench {
        Sizes::bench()
    } else {
        Sizes::check()
    };
    if !bench {
        println!("check run at small sizes (cargo test): the figures work; they measure nothing");
    }
    if let Err(e) = figures::run(&sizes) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
