//! Session configuration from the command line.

use crate::error::BusError;
use crate::publish::{Cache, Retention};
use clap::Args;
use std::path::PathBuf;
use std::time::Duration;

/// The bus flags of the commands that open a zenoh session (flattened into their flags). With
/// none of them, the embedded bus: one session with no network listener and no scouting,
/// talking to itself only.
#[derive(Debug, Clone, Default, Args)]
pub struct BusArgs {
    /// zenoh configuration file (JSON5).
    #[arg(short = 'c', long = "config", value_name = "FILE.json5")]
    pub config: Option<PathBuf>,
    /// zenoh mode.
    #[arg(short = 'm', long = "mode", value_name = "peer|client|router")]
    pub mode: Option<String>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Disable multicast scouting.
    #[arg(long = "no-multicast-scouting")]
    pub no_multicast_scouting: bool,
    /// Any zenoh setting as KEY:JSON5 (repeatable), e.g. --cfg 'scouting/gossip/enabled:false'.
    #[arg(long = "cfg", value_name = "KEY:JSON5")]
    pub cfg: Vec<String>,
    /// What each publisher keeps per key, for subscribers that join late or recover after a
    /// cut link or a router restart: a number of samples (0: none), or a span of the stream
    /// (`1h`) that each publisher turns into a count from its stream's period (60 batches of a
    /// minute; a few matrices) [default: 3600].
    #[arg(long = "cache", value_name = "SAMPLES|DURATION")]
    pub cache: Option<Cache>,
    /// Period of each publisher's heartbeat, which lets subscribers notice a loss when nothing
    /// new is published (`off`: none) [default: 1s].
    #[arg(long = "heartbeat", value_name = "DURATION|off")]
    pub heartbeat: Option<Period>,
    /// With `-e`: how long to wait for an endpoint to answer before giving up with an error
    /// (`off`: wait forever) [default: 30s].
    #[arg(long = "connect-timeout", value_name = "DURATION|off")]
    pub connect_timeout: Option<Period>,
}

/// How long a node waits for its `-e` endpoints by default.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

impl BusArgs {
    /// How long to wait for a connect endpoint to answer (none: `-e` not given, or `off`).
    pub fn connect_wait(&self) -> Option<Duration> {
        if self.connect.is_empty() {
            return None;
        }
        match self.connect_timeout {
            Some(Period(wait)) => wait,
            None => Some(CONNECT_TIMEOUT),
        }
    }
}

/// A period given as a duration (`1s`, `5m`), or `off` (also `0`) for none: the value of
/// `--heartbeat`, `--status-every` and the other flags that switch a periodic action off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Period(pub Option<Duration>);

impl std::str::FromStr for Period {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        if text == "off" || text == "0" {
            return Ok(Period(None));
        }
        match geomag_messages::time::parse_duration(text) {
            Ok(ns) if ns > 0 => Ok(Period(Some(Duration::from_nanos(ns as u64)))),
            _ => Err(format!(
                "expected a positive duration (90s, 5m, 1h) or off, got {text:?}"
            )),
        }
    }
}

fn insert(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), BusError> {
    config
        .insert_json5(key, value)
        .map_err(|e| BusError::Config(format!("{key} = {value}: {e}")))
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl BusArgs {
    /// What this node's publishers keep (`--cache`, `--heartbeat`).
    pub fn retention(&self) -> Retention {
        let default = Retention::default();
        Retention {
            cache: self.cache.unwrap_or(default.cache),
            heartbeat: self.heartbeat.map_or(default.heartbeat, |h| h.0),
        }
    }

    /// True when no session flag was given: the embedded bus.
    pub fn is_embedded(&self) -> bool {
        self.config.is_none()
            && self.mode.is_none()
            && self.connect.is_empty()
            && self.listen.is_empty()
            && !self.no_multicast_scouting
            && self.cfg.is_empty()
    }

    /// Bus flags for a peer on loopback (tests, one-host deployments).
    pub fn peer(listen: &[String], connect: &[String]) -> BusArgs {
        BusArgs {
            mode: Some("peer".to_string()),
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            no_multicast_scouting: true,
            cfg: vec!["scouting/gossip/enabled:false".to_string()],
            ..BusArgs::default()
        }
    }

    /// The zenoh configuration these flags describe.
    ///
    /// # Errors
    /// [`BusError::Config`] for an unreadable file or a refused setting.
    pub fn to_config(&self) -> Result<zenoh::Config, BusError> {
        if self.is_embedded() {
            return embedded_config();
        }
        let mut config = match &self.config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| BusError::Config(format!("{}: {e}", path.display())))?,
            None => zenoh::Config::default(),
        };
        if let Some(mode) = &self.mode {
            if !matches!(mode.as_str(), "peer" | "client" | "router") {
                return Err(BusError::Config(format!(
                    "mode {mode:?}: expected peer, client or router"
                )));
            }
            insert(&mut config, "mode", &format!("{mode:?}"))?;
        }
        if !self.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if self.no_multicast_scouting {
            insert(&mut config, "scouting/multicast/enabled", "false")?;
        }
        for kv in &self.cfg {
            let (key, value) = kv
                .split_once(':')
                .ok_or_else(|| BusError::Config(format!("--cfg {kv:?}: expected KEY:JSON5")))?;
            insert(&mut config, key, value)?;
        }
        // Publishers keep caches for late joiners; zenoh needs timestamps for them.
        insert(&mut config, "timestamping/enabled", "true")?;
        Ok(config)
    }
}

/// The embedded bus: a peer with no listener, no multicast scouting and no connect endpoints;
/// it reaches no one but itself.
///
/// # Errors
/// Never in practice; a refused setting would be [`BusError::Config`].
pub fn embedded_config() -> Result<zenoh::Config, BusError> {
    let mut config = zenoh::Config::default();
    insert(&mut config, "mode", "\"peer\"")?;
    insert(&mut config, "listen/endpoints", "[]")?;
    insert(&mut config, "connect/endpoints", "[]")?;
    insert(&mut config, "scouting/multicast/enabled", "false")?;
    insert(&mut config, "timestamping/enabled", "true")?;
    Ok(config)
}
