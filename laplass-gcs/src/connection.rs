//! The thin I/O layer: the socket (or `mavlink`'s connection for TCP and serial), a reader
//! task, frames signed here when a key is given, each received frame's sender and signature
//! verdict handed on with it, and every frame in both directions written to the tlog.
//!
//! UDP (`udpin`, `udpout`) uses a socket of its own rather than `mavlink`'s, because
//! `mavlink`'s `udpin` replies to whoever sent the last datagram, garbage included and
//! before any signature check: here replies go to the address [`crate::link::Link`] pinned
//! ([`Connection::set_reply_to`]), and a datagram from anyone else only reaches the tlog
//! and the counts. Other address forms (tcpout, tcpin, serial, udpbcast) have one peer
//! and go through `mavlink::connect_async`.
//!
//! Frames are built and signed here rather than by a connection's `send`, so the tlog holds
//! the exact bytes that went out; received frames are taken raw for the same reason. What a
//! frame's origin or signature means is the link's decision, not made here.

use crate::last_resort::SendHold;
use crate::link::{Origin, GCS_COMPONENT_ID, GCS_SYSTEM_ID};
use anyhow::Context;
use laplass_protocol::signing::{self, Signer};
use laplass_protocol::tlog::TlogWriter;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{AsyncMavConnection, MAVLinkMessageRaw, MavHeader, Message};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tracing::{debug, warn};

type Conn = mavlink::AsyncConnection<MavMessage>;

/// Datagrams waiting for the session; beyond this a flood is dropped at the socket (and
/// counted) instead of growing memory.
const QUEUE: usize = 4096;

/// A decoded frame from the vehicle side.
#[derive(Debug, Clone)]
pub struct Incoming {
    pub header: MavHeader,
    pub msg: MavMessage,
    /// 1 or 2.
    pub version: u8,
    pub origin: Origin,
}

/// Counts for the report.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ConnStats {
    pub sent: BTreeMap<String, u64>,
    pub received: BTreeMap<String, u64>,
    pub undecodable: u64,
    /// Received bytes that were no CRC-valid frame (noise, garbage, truncation).
    pub garbage_bytes: u64,
    /// Datagrams dropped because they came faster than they were read.
    pub overflow_dropped: u64,
    /// Frames not sent because nobody was known to send them to (before discovery).
    pub unsent: u64,
    pub tlog_records: u64,
    /// Bytes written to the tlog (records: 8-byte time stamp and frame).
    pub tlog_bytes: u64,
    /// Why the tlog stopped early: the first write that failed, or its size cap reached. The
    /// log stops there, the flight does not.
    pub tlog_error: Option<String>,
}

/// A bounded chunk of what arrived: a datagram, or one frame of a stream transport.
struct Received {
    from: Option<SocketAddr>,
    bytes: Vec<u8>,
}

enum Transport {
    Udp(Arc<UdpSocket>),
    Stream(Arc<Conn>),
}

pub struct Connection {
    transport: Transport,
    /// Where UDP frames go; None: not known yet (udpin before discovery).
    reply_to: Option<SocketAddr>,
    /// udpout's address: where the operator said the vehicle is.
    fixed_peer: Option<SocketAddr>,
    rx: mpsc::Receiver<Received>,
    overflow: Arc<AtomicU64>,
    reader: tokio::task::JoinHandle<()>,
    /// Shared with [`Self::last_resort`]'s sender, so that its frames' signing timestamps
    /// keep rising.
    signer: Option<Arc<Signer>>,
    sequence: u8,
    tlog: (PathBuf, TlogWriter<BufWriter<File>>),
    /// The tlog's size cap [bytes]: a flood of frames must not fill the disk.
    tlog_limit: u64,
    /// Frames of the last datagram not handed out yet.
    pending: std::collections::VecDeque<Incoming>,
    pub stats: ConnStats,
}

fn unix_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

/// Reads a signing key (see [`laplass_protocol::signing::read_key`]).
pub fn read_signing_key(path: &Path) -> anyhow::Result<[u8; 32]> {
    Ok(signing::read_key(path)?)
}

const ADDRESS_HELP: &str =
    "use udpin:HOST:PORT to listen for a vehicle, udpout:HOST:PORT to send to one, or tcpout:HOST:PORT";

impl Connection {
    /// Opens `address` and the tlog, which stops at `tlog_limit` bytes. With `signing_key`,
    /// outgoing frames are signed and each incoming frame's signature is checked (its
    /// [`Origin::auth`]).
    pub async fn open(
        address: &str,
        tlog_path: &Path,
        tlog_limit: u64,
        signing_key: Option<[u8; 32]>,
    ) -> anyhow::Result<Self> {
        let (tx, rx) = mpsc::channel(QUEUE);
        let overflow = Arc::new(AtomicU64::new(0));
        let (transport, fixed_peer, reader) = if let Some(at) = address.strip_prefix("udpin:") {
            let socket = UdpSocket::bind(at).await.with_context(|| {
                format!("cannot listen on `{address}` (is another program using that port?); {ADDRESS_HELP}")
            })?;
            let socket = Arc::new(socket);
            (Transport::Udp(socket.clone()), None, tokio::spawn(read_udp(socket, tx, overflow.clone())))
        } else if let Some(to) = address.strip_prefix("udpout:") {
            let peer = tokio::net::lookup_host(to)
                .await
                .ok()
                .and_then(|mut a| a.next())
                .with_context(|| format!("cannot resolve `{address}`; {ADDRESS_HELP}"))?;
            let local = if peer.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
            let socket = Arc::new(UdpSocket::bind(local).await.context("cannot open a UDP socket")?);
            (Transport::Udp(socket.clone()), Some(peer), tokio::spawn(read_udp(socket, tx, overflow.clone())))
        } else {
            let mut conn = mavlink::connect_async::<MavMessage>(address)
                .await
                .with_context(|| format!("cannot open `{address}`; {ADDRESS_HELP}"))?;
            // Vehicles and radios still send MAVLink 1; answer in MAVLink 2 regardless. No
            // signing set up on it: signatures are checked here, for every transport alike.
            conn.set_allow_recv_any_version(true);
            let conn = Arc::new(conn);
            (Transport::Stream(conn.clone()), None, tokio::spawn(read_stream(conn, tx, overflow.clone())))
        };
        let f = File::create(tlog_path).with_context(|| {
            format!("cannot create the tlog {}; pass --tlog FILE in a writable directory", tlog_path.display())
        })?;
        Ok(Connection {
            transport,
            reply_to: fixed_peer,
            fixed_peer,
            rx,
            overflow,
            reader,
            signer: signing_key.map(|k| Arc::new(Signer::new(k))),
            sequence: 0,
            tlog: (tlog_path.to_owned(), TlogWriter::new(BufWriter::new(f))),
            tlog_limit,
            pending: Default::default(),
            stats: ConnStats::default(),
        })
    }

    pub fn tlog_path(&self) -> &Path {
        &self.tlog.0
    }

    /// udpout's resolved address (where the operator said the vehicle is).
    pub fn fixed_peer(&self) -> Option<SocketAddr> {
        self.fixed_peer
    }

    /// Where UDP frames go from now on (the link's pinned address); ignored by stream
    /// transports, which have one peer.
    pub fn set_reply_to(&mut self, to: Option<SocketAddr>) {
        self.reply_to = to;
    }

    fn log(&mut self, bytes: &[u8]) {
        if self.stats.tlog_error.is_some() {
            return;
        }
        let record = 8 + bytes.len() as u64;
        if self.stats.tlog_bytes + record > self.tlog_limit {
            let e = format!(
                "the tlog {} reached its size cap of {} bytes (--tlog-max-mb); later frames are not logged",
                self.tlog.0.display(),
                self.tlog_limit
            );
            warn!("{e}");
            self.stats.tlog_error = Some(e);
            return;
        }
        match self.tlog.1.write_frame(unix_us(), bytes) {
            Ok(()) => {
                self.stats.tlog_records = self.tlog.1.records();
                self.stats.tlog_bytes += record;
            }
            Err(e) => {
                let e = format!("writing the tlog {} failed: {e}; it ends there", self.tlog.0.display());
                warn!("{e}");
                self.stats.tlog_error = Some(e);
            }
        }
    }

    /// Sends one message as system 255 / component 190 (MAVLink 2, signed with a key).
    pub async fn send(&mut self, msg: &MavMessage) -> anyhow::Result<()> {
        let header =
            MavHeader { system_id: GCS_SYSTEM_ID as u32, component_id: GCS_COMPONENT_ID, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        let raw = signing::encode_v2(self.signer.as_deref(), header, msg);
        self.log(raw.raw_bytes());
        *self.stats.sent.entry(msg.message_name().to_owned()).or_default() += 1;
        // A send that fails is what UDP does (nobody listening yet); it is not an error.
        match &self.transport {
            Transport::Udp(socket) => match self.reply_to {
                Some(to) => {
                    if let Err(e) = socket.send_to(raw.raw_bytes(), to).await {
                        debug!("send to {to} failed: {e}");
                    }
                }
                // `udpin` has nobody to send to until the vehicle has been found.
                None => self.stats.unsent += 1,
            },
            Transport::Stream(conn) => {
                if let Err(e) = conn.send_raw(&MAVLinkMessageRaw::V2(raw)).await {
                    debug!("send failed: {e}");
                }
            }
        }
        Ok(())
    }

    /// A sender of `msg` for [`crate::last_resort`], which runs in a panic hook: it builds and
    /// sends the frame without the async runtime or this connection (not logged: the tlog is
    /// this connection's). UDP only, where a send is one non-blocking system call; None for a
    /// stream transport or before the vehicle's address is known.
    pub fn last_resort(&self, msg: MavMessage) -> Option<SendHold> {
        let (Transport::Udp(socket), Some(to)) = (&self.transport, self.reply_to) else { return None };
        let (socket, signer) = (socket.clone(), self.signer.clone());
        Some(Box::new(move || {
            let header = MavHeader { system_id: GCS_SYSTEM_ID as u32, component_id: GCS_COMPONENT_ID, sequence: 0 };
            let raw = signing::encode_v2(signer.as_deref(), header, &msg);
            socket.try_send_to(raw.raw_bytes(), to).is_ok()
        }))
    }

    /// Splits what arrived into frames: each logged, its signature checked, decoded.
    fn take(&mut self, r: Received) {
        let (frames, garbage) = signing::split_frames(&r.bytes);
        self.stats.garbage_bytes += garbage as u64;
        for raw in frames {
            self.log(signing::raw_bytes(&raw));
            let auth = signing::verify(self.signer.as_deref(), &raw);
            let version = match raw {
                MAVLinkMessageRaw::V1(_) => 1u8,
                MAVLinkMessageRaw::V2(_) => 2u8,
            };
            match signing::decode(&raw) {
                Ok((header, msg)) => {
                    *self.stats.received.entry(msg.message_name().to_owned()).or_default() += 1;
                    self.pending.push_back(Incoming { header, msg, version, origin: Origin { address: r.from, auth } });
                }
                Err(e) => {
                    self.stats.undecodable += 1;
                    debug!("frame {} did not decode: {e}", raw.message_id());
                }
            }
        }
    }

    /// The next frame, decoded; `None` when `deadline` passes first (or the reader stopped).
    pub async fn recv_until(&mut self, deadline: tokio::time::Instant) -> anyhow::Result<Option<Incoming>> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Ok(Some(m));
            }
            let r = tokio::select! {
                r = self.rx.recv() => match r {
                    Some(r) => r,
                    None => {
                        tokio::time::sleep_until(deadline).await;
                        return Ok(None);
                    }
                },
                _ = tokio::time::sleep_until(deadline) => return Ok(None),
            };
            self.take(r);
        }
    }

    /// Flushes the tlog and stops the reader.
    pub fn close(mut self) -> ConnStats {
        self.reader.abort();
        self.stats.overflow_dropped = self.overflow.load(Ordering::Relaxed);
        if let Err(e) = self.tlog.1.flush() {
            self.stats.tlog_error.get_or_insert(format!("writing the tlog {} failed: {e}", self.tlog.0.display()));
        }
        self.stats
    }
}

fn forward(tx: &mpsc::Sender<Received>, overflow: &AtomicU64, r: Received) -> bool {
    match tx.try_send(r) {
        Ok(()) => true,
        Err(mpsc::error::TrySendError::Full(_)) => {
            overflow.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(mpsc::error::TrySendError::Closed(_)) => false,
    }
}

async fn read_udp(socket: Arc<UdpSocket>, tx: mpsc::Sender<Received>, overflow: Arc<AtomicU64>) {
    let mut buf = vec![0u8; 65_536];
    loop {
        match socket.recv_from(&mut buf).await {
            Ok((n, from)) => {
                if !forward(&tx, &overflow, Received { from: Some(from), bytes: buf[..n].to_vec() }) {
                    return;
                }
            }
            // ICMP errors from an earlier send surface here; they say nothing about what
            // arrives next.
            Err(e) => {
                debug!("UDP receive error: {e}");
                tokio::time::sleep(std::time::Duration::from_millis(1)).await;
            }
        }
    }
}

async fn read_stream(conn: Arc<Conn>, tx: mpsc::Sender<Received>, overflow: Arc<AtomicU64>) {
    loop {
        match conn.recv_raw().await {
            Ok(raw) => {
                let bytes = signing::raw_bytes(&raw).to_vec();
                if !forward(&tx, &overflow, Received { from: None, bytes }) {
                    return;
                }
            }
            Err(e) => {
                warn!("the connection stopped reading: {e}");
                return;
            }
        }
    }
}
