//! Helpers: loopback sessions, a probe that collects outputs, the real binary.

use geomag_bus::{BusArgs, Inbox, Overflow};
use std::net::TcpListener;
use std::path::PathBuf;
use std::time::Duration;

/// Every wait in these tests is bounded by this.
pub const TIMEOUT: Duration = Duration::from_secs(120);

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The endpoint of a loopback port.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A peer session listening on `port`, scouting off.
pub async fn listening(port: u16) -> zenoh::Session {
    let config = BusArgs::peer(&[endpoint(port)], &[]).to_config().unwrap();
    geomag_bus::open(config).await.unwrap()
}

/// A peer session connected to `port`, scouting off.
pub async fn connected(port: u16) -> zenoh::Session {
    let config = BusArgs::peer(&[], &[endpoint(port)]).to_config().unwrap();
    geomag_bus::open(config).await.unwrap()
}

/// A probe: collects every sample on `keys` without loss.
pub async fn probe(session: &zenoh::Session, keys: &[&str]) -> Inbox {
    let keys: Vec<String> = keys.iter().map(|k| k.to_string()).collect();
    Inbox::subscribe(session, &keys, 1 << 20, Overflow::Block)
        .await
        .unwrap()
}

/// Awaits a future with the test timeout.
pub async fn bounded<F: std::future::Future>(what: &str, f: F) -> F::Output {
    tokio::time::timeout(TIMEOUT, f)
        .await
        .unwrap_or_else(|_| panic!("timed out after {TIMEOUT:?}: {what}"))
}

/// The `geomag` binary built beside this test (cargo test --workspace builds it).
pub fn geomag_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap();
    let binary = dir.join("geomag");
    assert!(
        binary.exists(),
        "{} is missing: run the tests with `cargo test --workspace --all-targets`, which builds it",
        binary.display()
    );
    binary
}

/// Waits until something listens on a loopback port (a process starting up).
pub async fn wait_listening(port: u16) {
    bounded("a listener on the port", async {
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
}
