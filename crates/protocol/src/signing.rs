//! MAVLink 2 message signing as both ends of the link use it: the key file's format
//! ([`read_key`]), and a [`Signer`] that signs outgoing frames and says of each incoming
//! frame whether it carries a valid signature ([`Auth`]). What to do with an unsigned or
//! badly signed frame is the application's decision, not made here.
//!
//! The signature check is `mavlink`'s (`SigningData::verify_signature`): SHA-256 over the
//! key and the frame, and a timestamp that must grow per (link, system, component), so a
//! recorded frame played again is refused too.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message, SigningConfig, SigningData};
use std::path::{Path, PathBuf};

/// A key file larger than this is not a key (and is not read whole).
const MAX_KEY_FILE_BYTES: u64 = 1024;

/// Why a key file could not be used: the file and what to do.
#[derive(Debug)]
pub struct KeyError {
    pub path: PathBuf,
    pub message: String,
}

impl std::fmt::Display for KeyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

impl std::error::Error for KeyError {}

/// Reads a signing key: 64 hexadecimal digits (the 32-byte secret, surrounding white space
/// allowed), or a file of exactly 32 bytes. Only a regular file is read, so a FIFO or a
/// device given by mistake fails at once instead of hanging.
pub fn read_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let err = |message: String| KeyError { path: path.to_owned(), message };
    let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot read the signing key: {e}")))?;
    if !meta.is_file() {
        return Err(err("the signing key must be a regular file (64 hexadecimal digits or 32 bytes)".into()));
    }
    if meta.len() > MAX_KEY_FILE_BYTES {
        return Err(err(format!(
            "a signing key is 64 hexadecimal digits (the 32-byte secret) or a 32-byte binary file; this file has {} bytes",
            meta.len()
        )));
    }
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read the signing key: {e}")))?;
    if bytes.len() == 32 {
        let mut key = [0u8; 32];
        key.copy_from_slice(&bytes);
        return Ok(key);
    }
    let text = String::from_utf8_lossy(&bytes);
    let hex = text.trim();
    if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(err(format!(
            "a signing key is 64 hexadecimal digits (the 32-byte secret) or a 32-byte binary file; this file has {} bytes",
            bytes.len()
        )));
    }
    let mut key = [0u8; 32];
    for (i, k) in key.iter_mut().enumerate() {
        // Checked above: 64 ASCII hex digits.
        *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| err(e.to_string()))?;
    }
    Ok(key)
}

/// What a received frame's signature says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Auth {
    /// MAVLink 2, signed with our key, timestamp newer than the last of its stream.
    Signed,
    /// No signature (every MAVLink 1 frame, and MAVLink 2 without the signed flag).
    Unsigned,
    /// Signed, but not with our key, or replayed (an old timestamp).
    BadSignature,
}

/// Signs and verifies with one key (link id 0). One per connection: it holds the
/// timestamps that make replays fail.
pub struct Signer {
    data: SigningData,
}

impl Signer {
    pub fn new(key: [u8; 32]) -> Self {
        // allow_unsigned false: `verify_signature` is asked only about signed frames here.
        Signer { data: SigningData::from_config(SigningConfig::new(key, 0, true, false)) }
    }

    /// The signature verdict on a received frame.
    pub fn verify(&self, raw: &MAVLinkMessageRaw) -> Auth {
        match raw {
            MAVLinkMessageRaw::V1(_) => Auth::Unsigned,
            MAVLinkMessageRaw::V2(m) if m.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 => {
                Auth::Unsigned
            }
            MAVLinkMessageRaw::V2(m) if self.data.verify_signature(m) => Auth::Signed,
            MAVLinkMessageRaw::V2(_) => Auth::BadSignature,
        }
    }

    /// A signed MAVLink 2 frame of `msg`.
    pub fn encode(&self, header: MavHeader, msg: &MavMessage) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        self.data.sign_message(&mut raw);
        raw
    }
}

/// The verdict without a key: nothing can be checked, so everything counts as unsigned.
pub fn verify(signer: Option<&Signer>, raw: &MAVLinkMessageRaw) -> Auth {
    signer.map_or(Auth::Unsigned, |s| s.verify(raw))
}

/// A MAVLink 2 frame of `msg`, signed when there is a signer (its bytes: `raw_bytes()`).
pub fn encode_v2(signer: Option<&Signer>, header: MavHeader, msg: &MavMessage) -> MAVLinkV2MessageRaw {
    match signer {
        Some(s) => s.encode(header, msg),
        None => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, msg);
            raw
        }
    }
}

/// Splits a datagram (or any byte slice) into its CRC-valid MAVLink 1 and 2 frames, in
/// order; returns them and the number of bytes that belong to no valid frame.
pub fn split_frames(data: &[u8]) -> (Vec<MAVLinkMessageRaw>, usize) {
    let mut reader = mavlink::MavlinkReader::new(data);
    let mut frames = Vec::new();
    let mut used = 0;
    // The reader skips bytes that do not form a CRC-valid frame and ends with an EOF error.
    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
        used += raw_bytes(&raw).len();
        frames.push(raw);
    }
    (frames, data.len().saturating_sub(used))
}

/// A frame's header and message (`Err`: a message this dialect does not know).
pub fn decode(raw: &MAVLinkMessageRaw) -> Result<(MavHeader, MavMessage), mavlink::error::ParserError> {
    let msg = MavMessage::parse(raw.version(), raw.message_id(), raw.payload())?;
    let header = MavHeader { system_id: raw.system_id(), component_id: raw.component_id(), sequence: raw.sequence() };
    Ok((header, msg))
}

/// The bytes of a frame as it travelled.
pub fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;

    const H: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    #[test]
    fn keys_hex_or_binary_and_a_clear_error() {
        let d = tempfile::tempdir().unwrap();
        let hex = d.path().join("k.hex");
        std::fs::write(&hex, format!("{}\n", "0a".repeat(32))).unwrap();
        assert_eq!(read_key(&hex).unwrap(), [10u8; 32]);
        let bin = d.path().join("k.bin");
        std::fs::write(&bin, [7u8; 32]).unwrap();
        assert_eq!(read_key(&bin).unwrap(), [7u8; 32]);
        let bad = d.path().join("k.txt");
        std::fs::write(&bad, "my passphrase").unwrap();
        let e = read_key(&bad).unwrap_err().to_string();
        assert!(e.contains("k.txt") && e.contains("64 hexadecimal digits"), "{e}");
        let e = read_key(d.path()).unwrap_err().to_string();
        assert!(e.contains("regular file"), "{e}");
        let e = read_key(&d.path().join("none")).unwrap_err().to_string();
        assert!(e.contains("none") && e.contains("cannot read"), "{e}");
        let big = d.path().join("big");
        std::fs::write(&big, vec![b'a'; 4096]).unwrap();
        assert!(read_key(&big).unwrap_err().to_string().contains("4096 bytes"));
    }

    #[test]
    fn signed_unsigned_wrong_key_and_replay() {
        let ours = Signer::new([1; 32]);
        let theirs = Signer::new([2; 32]);
        let one = |bytes: &[u8]| {
            let (f, rest) = split_frames(bytes);
            assert_eq!((f.len(), rest), (1, 0));
            f.into_iter().next().unwrap()
        };
        let signed = ours.encode(H, &hb()).raw_bytes().to_vec();
        let receiver = Signer::new([1; 32]);
        assert_eq!(receiver.verify(&one(&signed)), Auth::Signed);
        // The same frame again is a replay.
        assert_eq!(receiver.verify(&one(&signed)), Auth::BadSignature);
        assert_eq!(receiver.verify(&one(theirs.encode(H, &hb()).raw_bytes())), Auth::BadSignature);
        assert_eq!(receiver.verify(&one(encode_v2(None, H, &hb()).raw_bytes())), Auth::Unsigned);
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(&mut v1, H, &hb()).unwrap();
        assert_eq!(receiver.verify(&one(&v1)), Auth::Unsigned);
        assert_eq!(verify(None, &one(&signed)), Auth::Unsigned);
        // A flipped bit in the payload breaks the CRC: no frame at all.
        let mut flipped = ours.encode(H, &hb()).raw_bytes().to_vec();
        flipped[12] ^= 1;
        assert_eq!(split_frames(&flipped).0.len(), 0);
    }

    #[test]
    fn datagrams_split_into_frames_and_leftovers() {
        let f = encode_v2(None, H, &hb()).raw_bytes().to_vec();
        let two = [f.clone(), vec![0xAB; 5], f.clone()].concat();
        let (frames, rest) = split_frames(&two);
        assert_eq!((frames.len(), rest), (2, 5));
        assert_eq!(raw_bytes(&frames[0]), &f[..]);
        let (none, rest) = split_frames(&[0x55]);
        assert!(none.is_empty() && rest == 1);
        assert_eq!(split_frames(&f[..f.len() - 1]).1, f.len() - 1);
    }
}
