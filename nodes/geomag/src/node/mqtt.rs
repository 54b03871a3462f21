//! `geomag mqtt`: INTERMAGNET real-time delivery. Subscribes to a station's `minute` stream
//! (and, with `--seconds`, its `corrected` stream) and publishes it to an MQTT broker in the
//! INTERMAGNET MQTT payload format (`geomag_formats::impf`), QoS 1, one message per minute or
//! per corrected batch.
//!
//! The pure [`outbox`] decides what to send and what is delivered; the [`journal`] keeps it on
//! disk with `--state`; this shell drives rumqttc's event loop and the bus. It reconnects
//! forever (backing off up to 30 s), except when the broker refuses the credentials: that is
//! an error, exit 1.

pub mod journal;
pub mod outbox;

use super::{log_refused, signal, Ready, STATUS_EVERY};
use crate::flag::Period;
use crate::outputs::corrected::StationFlags;
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use geomag_bus::{BusArgs, Inbox, Overflow};
use geomag_formats::iaga2002::IagaFile;
use geomag_formats::impf::{Cadence, FieldSample, Metadata};
use geomag_messages::{codec, CorrectedBatch, Topic};
use journal::Journal;
use outbox::{Cursor, Delivery, Entry, Outbox};
use rumqttc::{
    AsyncClient, ConnectReturnCode, ConnectionError, Event, MqttOptions, Outgoing, Packet, QoS,
    TlsConfiguration, Transport,
};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Messages handed to the client and not acknowledged, at most.
const WINDOW: usize = 32;

/// How long a stopping node waits for the broker to acknowledge what is in flight.
const DRAIN: Duration = Duration::from_secs(5);

/// The longest wait between two connection attempts.
const MAX_BACKOFF: Duration = Duration::from_secs(30);

/// The largest message written (a day's first with metadata, a batch of seconds with holes).
const MAX_PACKET: usize = 256 * 1024;

/// Flags of `geomag mqtt`.
#[derive(Debug, Clone, Args)]
pub struct MqttFlags {
    /// Station (IAGA code) whose streams are delivered.
    #[arg(long)]
    pub station: String,
    /// Variometer id of the streams delivered (default: the first one seen; another is
    /// refused, counted).
    #[arg(long)]
    pub sensor: Option<String>,
    /// Deliver the one-second corrected field too (topic `…/pt1s/…`, one message per batch).
    #[arg(long)]
    pub seconds: bool,
    /// The broker: `mqtts://HOST[:PORT]` (TLS, port 8883 by default), or `mqtt://HOST[:PORT]`
    /// for a local broker without TLS (port 1883).
    #[arg(long, value_name = "URL")]
    pub broker: Broker,
    /// CA certificate(s) (PEM) the broker's certificate must chain to (default: the system's
    /// roots).
    #[arg(long, value_name = "FILE.pem")]
    pub ca: Option<PathBuf>,
    /// User name at the broker, also the MQTT client id (the INTERMAGNET service requires it).
    #[arg(long)]
    pub username: String,
    /// A file holding the password (its first line).
    #[arg(long, value_name = "FILE")]
    pub password_file: PathBuf,
    /// Publication level of the topic: 1 raw, 2 edited with a preliminary baseline, 3
    /// quasi-definitive, 4 definitive.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub publication_level: u8,
    /// Keep the messages the broker has not acknowledged, and where each stream stands, in
    /// DIR/mqtt.state (a journal): a restart sends them and nothing twice.
    #[arg(long, value_name = "DIR")]
    pub state: Option<PathBuf>,
    /// Messages kept for the broker at most; beyond it the oldest are dropped (counted).
    #[arg(long, default_value_t = 100_000)]
    pub queue_limit: usize,
    /// An IAGA-2002 file of the station whose header keys (Source of Data, Station Name,
    /// latitude, longitude, elevation, sensor orientation, digital sampling) fill the
    /// metadata sent with each day's first message; the station flags override them.
    #[arg(long, value_name = "FILE")]
    pub station_header: Option<PathBuf>,
    /// The institute (metadata `institute`, IAGA-2002 "Source of Data").
    #[arg(long)]
    pub institute: Option<String>,
    /// The station's metadata.
    #[command(flatten)]
    pub station_info: StationFlags,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = STATUS_EVERY, value_name = "DURATION|off")]
    pub status_every: Period,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Where the broker is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Broker {
    /// Host name or address.
    pub host: String,
    /// Port.
    pub port: u16,
    /// Over TLS (`mqtts://`).
    pub tls: bool,
}

impl std::str::FromStr for Broker {
    type Err = String;
    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let (tls, rest) = if let Some(rest) = url.strip_prefix("mqtts://") {
            (true, rest)
        } else if let Some(rest) = url.strip_prefix("mqtt://") {
            (false, rest)
        } else {
            return Err(format!(
                "expected mqtts://HOST[:PORT] or mqtt://HOST[:PORT], got {url:?}"
            ));
        };
        let rest = rest.trim_end_matches('/');
        // An IPv6 address is bracketed: `[::1]:8883`.
        let (host, port) = match rest.strip_prefix('[') {
            Some(bracketed) => bracketed
                .split_once(']')
                .map(|(host, port)| (host, port.strip_prefix(':')))
                .ok_or_else(|| format!("{url:?}: no closing bracket"))?,
            None => match rest.rsplit_once(':') {
                Some((host, port)) => (host, Some(port)),
                None => (rest, None),
            },
        };
        let port = match port {
            Some(port) => port
                .parse()
                .map_err(|_| format!("{url:?}: the port {port:?} is not a number"))?,
            None if tls => 8883,
            None => 1883,
        };
        if host.is_empty() {
            return Err(format!("{url:?}: no host"));
        }
        Ok(Broker {
            host: host.to_string(),
            port,
            tls,
        })
    }
}

impl std::fmt::Display for Broker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let scheme = if self.tls { "mqtts" } else { "mqtt" };
        write!(f, "{scheme}://{}:{}", self.host, self.port)
    }
}

/// The validated settings of `geomag mqtt`.
#[derive(Debug, Clone)]
pub struct MqttConfig {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id (none: the first seen).
    pub sensor: Option<String>,
    /// Deliver the seconds too.
    pub seconds: bool,
    /// The broker.
    pub broker: Broker,
    /// The CA file (none: the system's roots).
    pub ca: Option<PathBuf>,
    /// User name and client id.
    pub username: String,
    /// The password.
    pub password: String,
    /// The topic's publication level.
    pub publication_level: u8,
    /// The journal's directory.
    pub state: Option<PathBuf>,
    /// Messages kept at most.
    pub queue_limit: usize,
    /// The day's metadata.
    pub metadata: Metadata,
    /// Period of the status line (none: no status line).
    pub status_every: Option<Duration>,
}

impl TryFrom<&MqttFlags> for MqttConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &MqttFlags) -> Result<Self> {
        geomag_messages::keys::validate_id("station", &flags.station)?;
        if let Some(sensor) = &flags.sensor {
            geomag_messages::keys::validate_id("sensor", sensor)?;
        }
        if flags.queue_limit == 0 {
            bail!("--queue-limit must be at least 1 message");
        }
        let password = std::fs::read_to_string(&flags.password_file)
            .with_context(|| {
                format!(
                    "cannot read the password file {}",
                    flags.password_file.display()
                )
            })?
            .lines()
            .next()
            .unwrap_or_default()
            .to_string();
        if password.is_empty() {
            bail!(
                "{}: the first line (the password) is empty",
                flags.password_file.display()
            );
        }
        if let Some(ca) = &flags.ca {
            if !flags.broker.tls {
                bail!("--ca {} goes with an mqtts:// broker", ca.display());
            }
        }
        Ok(MqttConfig {
            station: flags.station.clone(),
            sensor: flags.sensor.clone(),
            seconds: flags.seconds,
            broker: flags.broker.clone(),
            ca: flags.ca.clone(),
            username: flags.username.clone(),
            password,
            publication_level: flags.publication_level,
            state: flags.state.clone(),
            queue_limit: flags.queue_limit,
            metadata: metadata(flags)?,
            status_every: flags.status_every.0,
        })
    }
}

/// The metadata from `--station-header`, overridden by the station flags.
fn metadata(flags: &MqttFlags) -> Result<Metadata> {
    let mut metadata = match &flags.station_header {
        Some(path) => {
            let text = crate::inputs::files::read_text(path)?;
            let file = IagaFile::parse(&text).map_err(|e| anyhow!(e.in_file(path)))?;
            Metadata::from_iaga_header(&file)
        }
        None => Metadata::default(),
    };
    let info = &flags.station_info;
    let number = |flag: &str, value: &Option<String>| -> Result<Option<f64>> {
        value
            .as_deref()
            .map(|v| {
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| anyhow!("--{flag} {v:?}: not a number"))
            })
            .transpose()
    };
    if let Some(latitude) = number("latitude", &info.latitude)? {
        metadata.latitude = Some(latitude);
    }
    if let Some(longitude) = number("longitude", &info.longitude)? {
        metadata.longitude = Some(longitude);
    }
    if let Some(elevation) = number("elevation", &info.elevation)? {
        metadata.elevation = Some(elevation);
    }
    if let Some(name) = &info.station_name {
        metadata.name = Some(name.clone());
    }
    if let Some(institute) = &flags.institute {
        metadata.institute = Some(institute.clone());
    }
    Ok(metadata)
}

/// What a delivery run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MqttReport {
    /// Messages the broker acknowledged.
    pub delivered: u64,
    /// Messages not acknowledged when the node stopped (kept in the journal with `--state`).
    pub pending: usize,
    /// Messages dropped unsent because the queue was full.
    pub dropped: u64,
    /// Connections made to the broker.
    pub connections: u64,
    /// Payloads refused from the bus (undecodable, another sensor, off the cadence).
    pub refused: u64,
}

/// The TLS client configuration: the roots of `--ca`, else the system's.
fn tls_config(ca: Option<&Path>) -> Result<rustls::ClientConfig> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::CertificateDer;
    let mut roots = rustls::RootCertStore::empty();
    match ca {
        Some(path) => {
            let pem = std::fs::read(path)
                .with_context(|| format!("cannot read the CA file {}", path.display()))?;
            for cert in CertificateDer::pem_slice_iter(&pem) {
                let cert =
                    cert.map_err(|e| anyhow!("{}: not a PEM certificate: {e}", path.display()))?;
                roots
                    .add(cert)
                    .map_err(|e| anyhow!("{}: a certificate refused: {e}", path.display()))?;
            }
            if roots.is_empty() {
                bail!("{}: no certificate in the file", path.display());
            }
        }
        None => {
            for cert in rustls_native_certs::load_native_certs().certs {
                let _ = roots.add(cert);
            }
            if roots.is_empty() {
                bail!("no system root certificates found: give the broker's CA with --ca");
            }
        }
    }
    // ring, the provider zenoh's TLS links already build; rustls now deprecates it for lacking
    // post-quantum key exchange, which the alternative (aws-lc-rs, a C and cmake build) has.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    Ok(rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| anyhow!("TLS: {e}"))?
        .with_root_certificates(roots)
        .with_no_client_auth())
}

fn mqtt_options(config: &MqttConfig) -> Result<MqttOptions> {
    let broker = &config.broker;
    let mut options = MqttOptions::new(&config.username, &broker.host, broker.port);
    options
        .set_credentials(&config.username, &config.password)
        .set_keep_alive(Duration::from_secs(30))
        // The outbox hands again whatever a broken session had not acknowledged.
        .set_clean_session(true)
        .set_inflight(WINDOW as u16)
        .set_max_packet_size(MAX_PACKET, MAX_PACKET);
    if broker.tls {
        let tls = tls_config(config.ca.as_deref())?;
        options.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(
            Arc::new(tls),
        )));
    }
    Ok(options)
}

/// The bus side: decodes corrected batches and keeps to one sensor.
struct Streams {
    station: String,
    sensor: Option<String>,
    refused: u64,
}

impl Streams {
    /// The cadence and samples `(t, [X, Y, Z, S])` of a received batch, or why it is refused.
    fn samples(&mut self, key: &str, payload: &[u8]) -> Result<(Cadence, Vec<FieldSample>)> {
        let (cadence, sensor) = match Topic::parse(key)? {
            Topic::Minute { sensor, .. } => (Cadence::Minute, sensor),
            Topic::Corrected { sensor, .. } => (Cadence::Second, sensor),
            other => bail!("not a minute or corrected topic: {}", other.key()),
        };
        let batch: CorrectedBatch = codec::decode(payload)?;
        if batch.station != self.station || batch.sensor != sensor {
            bail!("payload names {}/{}", batch.station, batch.sensor);
        }
        match &self.sensor {
            Some(chosen) if *chosen != sensor => {
                bail!("sensor {sensor}, not {chosen}, the one delivered")
            }
            Some(_) => {}
            None => {
                tracing::info!(sensor, "delivering the streams of sensor {sensor}");
                self.sensor = Some(sensor);
            }
        }
        let samples = batch
            .samples
            .iter()
            .map(|s| (s.t_ns, [s.xyz[0], s.xyz[1], s.xyz[2], s.f]))
            .collect();
        Ok((cadence, samples))
    }
}

/// Why the link to the broker is down, and whether to keep trying.
fn connection_failure(broker: &Broker, username: &str, error: &ConnectionError) -> Result<()> {
    match error {
        ConnectionError::ConnectionRefused(
            code @ (ConnectReturnCode::BadUserNamePassword | ConnectReturnCode::NotAuthorized),
        ) => Err(anyhow!(
            "the broker {broker} refused the credentials of user {username:?} ({code:?}): check --username and --password-file"
        )),
        ConnectionError::ConnectionRefused(code @ ConnectReturnCode::BadClientId) => Err(anyhow!(
            "the broker {broker} refused the client id {username:?} ({code:?})"
        )),
        _ => Ok(()),
    }
}

/// Delivers until `shutdown`; then waits up to 5 s for what is in flight to be acknowledged.
///
/// # Errors
/// The broker refused the credentials; the journal cannot be read or written; a bus
/// declaration failed.
pub async fn run(
    session: &zenoh::Session,
    config: MqttConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<MqttReport> {
    let delivery = Delivery {
        iaga: config.station.clone(),
        publication_level: config.publication_level,
        metadata: config.metadata.clone(),
    };
    let (mut journal, mut outbox) = match &config.state {
        Some(dir) => {
            let (journal, restored) = Journal::open(dir)?;
            if !restored.pending.is_empty() {
                tracing::info!(
                    pending = restored.pending.len(),
                    "resuming with messages the broker had not acknowledged"
                );
            }
            let outbox = Outbox::new(
                delivery,
                restored.cursor,
                restored.pending,
                config.queue_limit,
                WINDOW,
            );
            (Some(journal), outbox)
        }
        None => (
            None,
            Outbox::new(
                delivery,
                Cursor::default(),
                Vec::new(),
                config.queue_limit,
                WINDOW,
            ),
        ),
    };
    let sensor = config.sensor.clone().unwrap_or_else(|| "*".to_string());
    let mut keys = vec![Topic::Minute {
        station: config.station.clone(),
        sensor: sensor.clone(),
    }
    .key()];
    if config.seconds {
        keys.push(
            Topic::Corrected {
                station: config.station.clone(),
                sensor,
            }
            .key(),
        );
    }
    let mut inbox = Inbox::subscribe(session, &keys, 1024, Overflow::Block).await?;
    let mut streams = Streams {
        station: config.station.clone(),
        sensor: config.sensor.clone(),
        refused: 0,
    };
    let (client, mut eventloop) = AsyncClient::new(mqtt_options(&config)?, WINDOW);
    tracing::info!(broker = %config.broker, keys = ?keys, "delivering to the broker");
    signal(ready);

    let mut report = MqttReport::default();
    let mut entries: Vec<Entry> = Vec::new();
    let mut failures = 0u64;
    let mut backoff = Duration::from_millis(250);
    let mut retry_at: Option<tokio::time::Instant> = None;
    let mut stopping: Option<tokio::time::Instant> = None;
    let mut bus_open = true;
    let mut status = crate::progress::status_ticker(config.status_every);
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        for (topic, payload) in outbox.next_requests() {
            // The channel holds the window: a full one is a logic error, not back-pressure.
            client
                .try_publish(topic, QoS::AtLeastOnce, false, payload)
                .map_err(|e| anyhow!("handing a message to the MQTT client: {e}"))?;
        }
        if stopping.is_some() && outbox.pending() == 0 {
            break;
        }
        let event = {
            // After a failure the wait before the next attempt is part of the poll, so that
            // the bus is drained meanwhile (a full inbox would hold the publishers back).
            let retry = retry_at.take();
            let poll = async {
                if let Some(at) = retry {
                    tokio::time::sleep_until(at).await;
                }
                eventloop.poll().await
            };
            let mut poll = std::pin::pin!(poll);
            loop {
                let deadline = stopping.unwrap_or_else(far_future);
                tokio::select! {
                    event = &mut poll => break Some(event),
                    received = inbox.recv(), if bus_open && stopping.is_none() => {
                        let Some(received) = received else {
                            bus_open = false;
                            continue;
                        };
                        match streams.samples(&received.key, &received.payload) {
                            Ok((cadence, samples)) => {
                                if let Err(e) = outbox.offer(cadence, &samples, &mut entries) {
                                    streams.refused += 1;
                                    log_refused(streams.refused, &received.key, &e.to_string());
                                }
                            }
                            Err(e) => {
                                streams.refused += 1;
                                log_refused(streams.refused, &received.key, &format!("{e:#}"));
                            }
                        }
                        flush(&mut journal, &mut entries, &outbox)?;
                        for (topic, payload) in outbox.next_requests() {
                            client
                                .try_publish(topic, QoS::AtLeastOnce, false, payload)
                                .map_err(|e| anyhow!("handing a message to the MQTT client: {e}"))?;
                        }
                    }
                    _ = status.tick() => log_status(&outbox, &report, streams.refused),
                    () = &mut shutdown, if stopping.is_none() => {
                        stopping = Some(tokio::time::Instant::now() + DRAIN);
                        inbox.close();
                        if outbox.pending() == 0 {
                            break None;
                        }
                    }
                    () = tokio::time::sleep_until(deadline), if stopping.is_some() => break None,
                }
            }
        };
        let Some(event) = event else { break };
        match event {
            Ok(Event::Incoming(Packet::ConnAck(_))) => {
                report.connections += 1;
                backoff = Duration::from_millis(250);
                tracing::info!(broker = %config.broker, pending = outbox.pending(), "connected to the broker");
                outbox.connected();
            }
            Ok(Event::Outgoing(Outgoing::Publish(pkid))) => outbox.written(pkid),
            Ok(Event::Incoming(Packet::PubAck(ack))) => {
                outbox.acked(ack.pkid, &mut entries);
                flush(&mut journal, &mut entries, &outbox)?;
            }
            Ok(_) => {}
            Err(e) => {
                connection_failure(&config.broker, &config.username, &e)?;
                outbox.disconnected();
                failures += 1;
                if failures <= 10 || failures.is_multiple_of(100) {
                    tracing::warn!(broker = %config.broker, failures, pending = outbox.pending(), "broker unreachable, retrying in {backoff:?}: {e}");
                }
                if stopping.is_some() {
                    break;
                }
                retry_at = Some(tokio::time::Instant::now() + backoff);
                backoff = (backoff * 2).min(MAX_BACKOFF);
            }
        }
    }
    let stats = outbox.stats();
    report.delivered = stats.acked;
    report.dropped = stats.dropped;
    report.pending = outbox.pending();
    report.refused = streams.refused;
    log_status(&outbox, &report, streams.refused);
    if report.pending > 0 {
        match &journal {
            Some(journal) => tracing::info!(
                pending = report.pending,
                "kept for the next start in {}",
                journal.path().display()
            ),
            None => tracing::warn!(
                pending = report.pending,
                "messages not acknowledged are lost: run with --state DIR to keep them"
            ),
        }
    }
    let _ = client.try_disconnect();
    Ok(report)
}

/// An instant no run reaches (the deadline of a branch that is disabled).
fn far_future() -> tokio::time::Instant {
    tokio::time::Instant::now() + Duration::from_secs(86_400 * 365)
}

/// Writes the outbox's changes to the journal, if there is one.
fn flush(journal: &mut Option<Journal>, entries: &mut Vec<Entry>, outbox: &Outbox) -> Result<()> {
    if let Some(journal) = journal {
        journal.append(entries, outbox)?;
    }
    entries.clear();
    Ok(())
}

fn log_status(outbox: &Outbox, report: &MqttReport, refused: u64) {
    let stats = outbox.stats();
    tracing::info!(
        node = "mqtt",
        "status: messages queued {}, delivered {}, pending {}, dropped {}, samples repeated {}, refused {refused} payloads, connections {}",
        stats.queued,
        stats.acked,
        outbox.pending(),
        stats.dropped,
        stats.repeated_samples,
        report.connections
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_urls() {
        let parse = |s: &str| s.parse::<Broker>();
        assert_eq!(
            parse("mqtts://gin-mqtt.bgs.ac.uk").unwrap(),
            Broker {
                host: "gin-mqtt.bgs.ac.uk".into(),
                port: 8883,
                tls: true
            }
        );
        assert_eq!(parse("mqtt://127.0.0.1:1884/").unwrap().port, 1884);
        assert_eq!(parse("mqtts://[::1]:8884").unwrap().host, "::1");
        assert!(parse("https://example.org").is_err());
        assert!(parse("mqtts://host:port").is_err());
        assert!(parse("mqtts://").is_err());
    }
}
