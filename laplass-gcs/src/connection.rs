//! The thin I/O layer: one MAVLink connection (`mavlink::connect_async`, so every address
//! form it knows works: udpin, udpout, tcpin, tcpout, serial), a reader task, frames signed
//! here when a key is given, and every frame in both directions written to the tlog.
//!
//! Frames are built and signed here rather than by the connection's `send`, so the tlog
//! holds the exact bytes that went out; received frames are taken raw for the same reason.

use crate::link::{GCS_COMPONENT_ID, GCS_SYSTEM_ID};
use anyhow::Context;
use laplass_protocol::tlog::TlogWriter;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{
    AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message, SigningConfig, SigningData,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};
use tokio::sync::mpsc;
use tracing::{debug, warn};

type Conn = mavlink::AsyncConnection<MavMessage>;

/// A decoded frame from the vehicle side.
#[derive(Debug, Clone)]
pub struct Incoming {
    pub header: MavHeader,
    pub msg: MavMessage,
    /// 1 or 2.
    pub version: u8,
}

/// Counts for the report.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ConnStats {
    pub sent: BTreeMap<String, u64>,
    pub received: BTreeMap<String, u64>,
    pub undecodable: u64,
    pub tlog_records: u64,
}

pub struct Connection {
    conn: Arc<Conn>,
    rx: mpsc::UnboundedReceiver<MAVLinkMessageRaw>,
    reader: tokio::task::JoinHandle<()>,
    signer: Option<SigningData>,
    sequence: u8,
    tlog: (PathBuf, TlogWriter<BufWriter<File>>),
    pub stats: ConnStats,
}

fn unix_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

/// Reads a signing key: 64 hexadecimal digits (the 32-byte secret), or a file of exactly 32
/// bytes.
pub fn read_signing_key(path: &Path) -> anyhow::Result<[u8; 32]> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read the signing key", path.display()))?;
    if bytes.len() == 32 {
        return Ok(bytes.try_into().expect("length checked"));
    }
    let text = String::from_utf8_lossy(&bytes);
    let hex = text.trim();
    anyhow::ensure!(
        hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()),
        "{}: a signing key is 64 hexadecimal digits (the 32-byte secret) or a 32-byte binary file; this file has {} bytes",
        path.display(),
        bytes.len()
    );
    let mut key = [0u8; 32];
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("hex digits checked");
    }
    Ok(key)
}

impl Connection {
    /// Opens `address` and the tlog. With `signing_key`, outgoing frames are signed and
    /// incoming ones must carry a valid signature unless `accept_unsigned`.
    pub async fn open(
        address: &str,
        tlog_path: &Path,
        signing_key: Option<[u8; 32]>,
        accept_unsigned: bool,
    ) -> anyhow::Result<Self> {
        let mut conn = mavlink::connect_async::<MavMessage>(address).await.with_context(|| {
            format!("cannot open `{address}`; use udpin:HOST:PORT to listen for a vehicle, udpout:HOST:PORT to send to one, or tcpout:HOST:PORT")
        })?;
        // Vehicles and radios still send MAVLink 1; answer in MAVLink 2 regardless.
        conn.set_allow_recv_any_version(true);
        let signer = signing_key.map(|k| {
            conn.setup_signing(Some(SigningConfig::new(k, 0, true, accept_unsigned)));
            SigningData::from_config(SigningConfig::new(k, 0, true, accept_unsigned))
        });
        let f = File::create(tlog_path).with_context(|| {
            format!("cannot create the tlog {}; pass --tlog FILE in a writable directory", tlog_path.display())
        })?;
        let conn = Arc::new(conn);
        let (tx, rx) = mpsc::unbounded_channel();
        let c = conn.clone();
        let reader = tokio::spawn(async move {
            loop {
                match c.recv_raw().await {
                    Ok(raw) => {
                        if tx.send(raw).is_err() {
                            return;
                        }
                    }
                    // UDP retries inside recv_raw; an error here ends a stream transport.
                    Err(e) => {
                        warn!("the connection stopped reading: {e}");
                        return;
                    }
                }
            }
        });
        Ok(Connection {
            conn,
            rx,
            reader,
            signer,
            sequence: 0,
            tlog: (tlog_path.to_owned(), TlogWriter::new(BufWriter::new(f))),
            stats: ConnStats::default(),
        })
    }

    pub fn tlog_path(&self) -> &Path {
        &self.tlog.0
    }

    fn log(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        self.tlog
            .1
            .write_frame(unix_us(), bytes)
            .with_context(|| format!("writing the tlog {}", self.tlog.0.display()))?;
        self.stats.tlog_records = self.tlog.1.records();
        Ok(())
    }

    /// Sends one message as system 255 / component 190 (MAVLink 2, signed with a key).
    pub async fn send(&mut self, msg: &MavMessage) -> anyhow::Result<()> {
        let header =
            MavHeader { system_id: GCS_SYSTEM_ID as u32, component_id: GCS_COMPONENT_ID, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signer {
            Some(s) => {
                raw.serialize_message_for_signing(header, msg);
                s.sign_message(&mut raw);
            }
            None => raw.serialize_message(header, msg),
        }
        let bytes = raw.raw_bytes().to_vec();
        self.log(&bytes)?;
        *self.stats.sent.entry(msg.message_name().to_owned()).or_default() += 1;
        // `udpin` has nobody to send to until the vehicle has spoken; that is not an error.
        if let Err(e) = self.conn.send_raw(&MAVLinkMessageRaw::V2(raw)).await {
            debug!("send failed: {e}");
        }
        Ok(())
    }

    /// The next frame, decoded; `None` when `deadline` passes first (or the reader stopped).
    pub async fn recv_until(&mut self, deadline: tokio::time::Instant) -> anyhow::Result<Option<Incoming>> {
        loop {
            let raw = tokio::select! {
                r = self.rx.recv() => match r {
                    Some(r) => r,
                    None => {
                        tokio::time::sleep_until(deadline).await;
                        return Ok(None);
                    }
                },
                _ = tokio::time::sleep_until(deadline) => return Ok(None),
            };
            let (bytes, version) = match &raw {
                MAVLinkMessageRaw::V1(m) => (m.raw_bytes().to_vec(), 1u8),
                MAVLinkMessageRaw::V2(m) => (m.raw_bytes().to_vec(), 2u8),
            };
            self.log(&bytes)?;
            match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                Ok(msg) => {
                    *self.stats.received.entry(msg.message_name().to_owned()).or_default() += 1;
                    let header = MavHeader {
                        system_id: raw.system_id(),
                        component_id: raw.component_id(),
                        sequence: raw.sequence(),
                    };
                    return Ok(Some(Incoming { header, msg, version }));
                }
                Err(e) => {
                    self.stats.undecodable += 1;
                    debug!("frame {} did not decode: {e}", raw.message_id());
                }
            }
        }
    }

    /// Flushes the tlog and stops the reader.
    pub fn close(mut self) -> anyhow::Result<ConnStats> {
        self.reader.abort();
        self.tlog.1.flush().with_context(|| format!("writing the tlog {}", self.tlog.0.display()))?;
        Ok(self.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signing_keys_hex_or_binary_and_a_clear_error() {
        let d = tempfile::tempdir().unwrap();
        let hex = d.path().join("k.hex");
        std::fs::write(&hex, format!("{}\n", "0a".repeat(32))).unwrap();
        assert_eq!(read_signing_key(&hex).unwrap(), [10u8; 32]);
        let bin = d.path().join("k.bin");
        std::fs::write(&bin, [7u8; 32]).unwrap();
        assert_eq!(read_signing_key(&bin).unwrap(), [7u8; 32]);
        let bad = d.path().join("k.txt");
        std::fs::write(&bad, "my passphrase").unwrap();
        let e = read_signing_key(&bad).unwrap_err().to_string();
        assert!(e.contains("k.txt") && e.contains("64 hexadecimal digits"), "{e}");
    }
}
