//! `.tlog` files: the telemetry-log format of MAVProxy, QGroundControl and Mission Planner.
//!
//! A tlog is a plain sequence of records, each an 8-byte big-endian timestamp (microseconds
//! since the Unix epoch) followed by one raw MAVLink frame (v1 or v2, signed or not). There is
//! no header; the frame's own length fields say where the next record starts. The replay
//! vehicle and the ground station write what they receive with [`TlogWriter`]; [`TlogReader`] reads a tlog back (tests use it,
//! and it keeps the timestamps that `mavlink`'s `file:` connection drops).

use std::io::{self, Read, Write};

/// Start-of-frame byte of MAVLink 1.
const STX_V1: u8 = 0xFE;
/// Start-of-frame byte of MAVLink 2.
const STX_V2: u8 = 0xFD;
/// `incompat_flags` bit meaning a 13-byte signature follows the checksum.
const IFLAG_SIGNED: u8 = 0x01;

/// Total length of the MAVLink frame starting at `frame[0]`, from its header alone, or `None`
/// when the bytes do not start a frame or are too short to tell.
pub fn frame_len(frame: &[u8]) -> Option<usize> {
    match *frame.first()? {
        // STX, len, seq, sysid, compid, msgid, payload, crc(2)
        STX_V1 => Some(6 + *frame.get(1)? as usize + 2),
        // STX, len, incompat, compat, seq, sysid, compid, msgid(3), payload, crc(2), [sig(13)]
        STX_V2 => {
            let signed = frame.get(2)? & IFLAG_SIGNED != 0;
            Some(10 + *frame.get(1)? as usize + 2 + if signed { 13 } else { 0 })
        }
        _ => None,
    }
}

/// Appends records to a tlog.
#[derive(Debug)]
pub struct TlogWriter<W: Write> {
    out: W,
    records: u64,
}

impl<W: Write> TlogWriter<W> {
    /// Wraps `out` (wrap a file in a `BufWriter`; call [`TlogWriter::flush`] before exit).
    pub fn new(out: W) -> Self {
        Self { out, records: 0 }
    }

    /// Writes one record: `unix_us` big-endian, then the raw frame bytes.
    pub fn write_frame(&mut self, unix_us: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Returns the underlying writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// One tlog record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlogRecord {
    /// Timestamp, microseconds since the Unix epoch.
    pub unix_us: u64,
    /// The raw MAVLink frame.
    pub frame: Vec<u8>,
}

/// Reads records from a tlog.
#[derive(Debug)]
pub struct TlogReader<R: Read> {
    input: R,
}

impl<R: Read> TlogReader<R> {
    /// Wraps `input`.
    pub fn new(input: R) -> Self {
        Self { input }
    }

    /// The next record, `Ok(None)` at a clean end of file, or an `InvalidData` /
    /// `UnexpectedEof` error for a corrupt or truncated log.
    pub fn next_record(&mut self) -> io::Result<Option<TlogRecord>> {
        let mut ts = [0u8; 8];
        // A clean end is EOF before the first byte of a record; anything later is truncation.
        let mut got = 0;
        while got < ts.len() {
            let n = self.input.read(&mut ts[got..])?;
            if n == 0 {
                if got == 0 {
                    return Ok(None);
                }
                return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "tlog ends inside a timestamp"));
            }
            got += n;
        }
        let mut head = [0u8; 3];
        self.input.read_exact(&mut head)?;
        let len = frame_len(&head).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("tlog record does not start a MAVLink frame (byte 0x{:02x})", head[0]),
            )
        })?;
        let mut frame = vec![0u8; len];
        frame[..3].copy_from_slice(&head);
        self.input.read_exact(&mut frame[3..])?;
        Ok(Some(TlogRecord { unix_us: u64::from_be_bytes(ts), frame }))
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = io::Result<TlogRecord>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record().transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MavMessage, HEARTBEAT_DATA};

    fn heartbeat_frame(seq: u8) -> Vec<u8> {
        let mut buf = Vec::new();
        let header = mavlink::MavHeader { system_id: 255, component_id: 190, sequence: seq };
        mavlink::write_v2_msg(&mut buf, header, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())).unwrap();
        buf
    }

    #[test]
    fn round_trip_with_big_endian_stamps() {
        let mut w = TlogWriter::new(Vec::new());
        let frames = [heartbeat_frame(0), heartbeat_frame(1)];
        w.write_frame(1_700_000_000_000_001, &frames[0]).unwrap();
        w.write_frame(1_700_000_000_000_002, &frames[1]).unwrap();
        assert_eq!(w.records(), 2);
        let bytes = w.into_inner();
        assert_eq!(&bytes[..8], &1_700_000_000_000_001u64.to_be_bytes());
        assert_eq!(frame_len(&bytes[8..]), Some(frames[0].len()));
        let recs: Vec<_> = TlogReader::new(&bytes[..]).collect::<io::Result<_>>().unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].unix_us, 1_700_000_000_000_002);
        assert_eq!(recs[1].frame, frames[1]);
    }

    #[test]
    fn truncated_log_is_an_error() {
        let mut w = TlogWriter::new(Vec::new());
        w.write_frame(5, &heartbeat_frame(0)).unwrap();
        let bytes = w.into_inner();
        let mut r = TlogReader::new(&bytes[..bytes.len() - 1]);
        assert!(r.next_record().is_err());
        let mut r = TlogReader::new(&bytes[..4]);
        assert!(r.next_record().is_err());
        let mut r = TlogReader::new(&[][..]);
        assert!(r.next_record().unwrap().is_none());
    }

    #[test]
    fn frame_lengths() {
        assert_eq!(frame_len(&[STX_V1, 9]), Some(17));
        assert_eq!(frame_len(&[STX_V2, 9, 0]), Some(21));
        assert_eq!(frame_len(&[STX_V2, 9, IFLAG_SIGNED]), Some(34));
        assert_eq!(frame_len(&[0x00, 9, 0]), None);
    }
}
