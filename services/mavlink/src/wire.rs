//! MAVLink on the wire: one UDP datagram split into frames, each checked (framing, length,
//! CRC with the message's CRC_EXTRA, payload) and decoded with the `mavlink` crate's `common`
//! dialect, every bad frame counted, never a panic; and the messages the bridge sends,
//! serialised into a fixed buffer (no allocation).
//!
//! A datagram may hold several frames (ArduPilot packs them). MAVLink 1 (`0xFE`) and 2
//! (`0xFD`, signed or not) are read; what cannot be read is a [`Verdict::Rejected`]: bytes
//! before a frame marker, a frame cut short, a CRC mismatch, an unsupported incompatibility
//! flag (32-bit system ids: the rest of the datagram is skipped), a payload the dialect refuses
//! (an enum value it does not know). A well-formed frame of a message the `common` dialect does
//! not define (ArduPilot's own, say) is [`Verdict::Unknown`]: counted, not an error.

use mavlink::consts::v2::IFLAG_SIGNED;
use mavlink::dialects::common::MavMessage;
use mavlink::{MAV_STX, MAV_STX_V2, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

/// What became of one frame of a datagram.
#[derive(Debug)]
pub enum Verdict<'a> {
    /// A valid message of the dialect.
    Message(MavHeader, &'a MavMessage),
    /// A well-formed frame whose message id the dialect does not define.
    Unknown(u32),
    /// Bytes that are not a valid frame.
    Rejected(Rejection),
}

/// Why bytes were rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Bytes before a frame marker.
    Garbage,
    /// A frame longer than what is left of the datagram.
    Truncated,
    /// The checksum does not match.
    Crc,
    /// A MAVLink 2 incompatibility flag this reader does not support.
    Unsupported,
    /// The dialect refused the payload (an unknown enum value, a payload too long).
    Payload,
}

/// Counts of what the link read, for the health report and the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Valid messages of the dialect.
    pub messages: u64,
    /// Well-formed frames of messages outside the dialect (ignored).
    pub unknown: u64,
    /// Rejected frames or byte runs.
    pub rejected: u64,
}

impl Counts {
    /// Adds one verdict.
    pub fn add(&mut self, v: &Verdict<'_>) {
        match v {
            Verdict::Message(..) => self.messages += 1,
            Verdict::Unknown(_) => self.unknown += 1,
            Verdict::Rejected(_) => self.rejected += 1,
        }
    }
}

/// Splits a datagram into frames and calls `f` with each verdict, in order (the message
/// decoded on the stack: nothing is allocated).
pub fn decode_datagram(buf: &[u8], mut f: impl FnMut(Verdict<'_>)) {
    let mut i = 0;
    while i < buf.len() {
        let rest = &buf[i..];
        let (version, header_len, marker) = match rest[0] {
            MAV_STX_V2 => (MavlinkVersion::V2, 10usize, true),
            MAV_STX => (MavlinkVersion::V1, 6usize, true),
            _ => (MavlinkVersion::V2, 0, false),
        };
        if !marker {
            // Skip to the next marker: one rejection for the whole run of garbage.
            let skip =
                rest.iter().position(|&b| b == MAV_STX_V2 || b == MAV_STX).unwrap_or(rest.len());
            f(Verdict::Rejected(Rejection::Garbage));
            i += skip;
            continue;
        }
        if rest.len() < header_len + 2 {
            f(Verdict::Rejected(Rejection::Truncated));
            return;
        }
        let len = usize::from(rest[1]);
        let (signature, msgid, seq, sys, comp) = match version {
            MavlinkVersion::V2 => {
                let incompat = rest[2];
                if incompat & !IFLAG_SIGNED != 0 {
                    f(Verdict::Rejected(Rejection::Unsupported));
                    return;
                }
                let sig = if incompat & IFLAG_SIGNED != 0 { 13 } else { 0 };
                (sig, u32::from_le_bytes([rest[7], rest[8], rest[9], 0]), rest[4], rest[5], rest[6])
            }
            MavlinkVersion::V1 => (0, u32::from(rest[5]), rest[2], rest[3], rest[4]),
        };
        let total = header_len + len + 2 + signature;
        if rest.len() < total {
            f(Verdict::Rejected(Rejection::Truncated));
            return;
        }
        i += total;
        let payload = &rest[header_len..header_len + len];
        let crc = u16::from_le_bytes([rest[header_len + len], rest[header_len + len + 1]]);
        if MavMessage::default_message_from_id(msgid).is_none() {
            f(Verdict::Unknown(msgid));
            continue;
        }
        let extra = MavMessage::extra_crc(msgid);
        if mavlink::calculate_crc(&rest[1..header_len + len], extra) != crc {
            f(Verdict::Rejected(Rejection::Crc));
            continue;
        }
        match MavMessage::parse(version, msgid, payload) {
            Ok(m) => {
                let header =
                    MavHeader { system_id: u32::from(sys), component_id: comp, sequence: seq };
                f(Verdict::Message(header, &m));
            }
            Err(_) => f(Verdict::Rejected(Rejection::Payload)),
        }
    }
}

/// A MAVLink 2 frame being built: a fixed buffer, reused for every message sent.
#[derive(Debug)]
pub struct Encoder {
    raw: MAVLinkV2MessageRaw,
    system_id: u8,
    component_id: u8,
    sequence: u8,
}

impl Encoder {
    /// Frames sent as system `system_id`, component `component_id`.
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self { raw: MAVLinkV2MessageRaw::new(), system_id, component_id, sequence: 0 }
    }

    /// Serialises `msg` with the next sequence number; the bytes to send.
    pub fn encode(&mut self, msg: &MavMessage) -> &[u8] {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.raw = MAVLinkV2MessageRaw::new();
        self.raw.serialize_message(header, msg);
        self.raw.raw_bytes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{
        ATTITUDE_DATA, HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
    };

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    /// What a test keeps of a verdict.
    #[derive(Debug)]
    enum Seen {
        Message(MavHeader, Box<MavMessage>),
        Unknown(u32),
        Rejected(Rejection),
    }

    fn collect(buf: &[u8]) -> (Vec<Seen>, Counts) {
        let mut out = Vec::new();
        let mut c = Counts::default();
        decode_datagram(buf, |v| {
            c.add(&v);
            out.push(match v {
                Verdict::Message(h, m) => Seen::Message(h, Box::new(m.clone())),
                Verdict::Unknown(id) => Seen::Unknown(id),
                Verdict::Rejected(r) => Seen::Rejected(r),
            });
        });
        (out, c)
    }

    #[test]
    fn encoded_frames_decode_back_several_per_datagram() {
        let mut e = Encoder::new(1, 1);
        let mut dgram = e.encode(&heartbeat()).to_vec();
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1234,
            yaw: -1.5,
            yawspeed: 0.25,
            ..Default::default()
        });
        dgram.extend_from_slice(e.encode(&att));
        let (v, c) = collect(&dgram);
        assert_eq!(c, Counts { messages: 2, unknown: 0, rejected: 0 });
        match &v[1] {
            Seen::Message(h, m) => {
                assert_eq!((h.system_id, h.component_id, h.sequence), (1, 1, 1));
                let MavMessage::ATTITUDE(a) = m.as_ref() else { panic!("{m:?}") };
                assert_eq!((a.time_boot_ms, a.yaw, a.yawspeed), (1234, -1.5, 0.25));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn bad_bytes_are_counted_never_a_panic() {
        let mut e = Encoder::new(1, 1);
        let good = e.encode(&heartbeat()).to_vec();
        // garbage before a frame: one rejection, then the frame
        let mut g = b"hello".to_vec();
        g.extend_from_slice(&good);
        assert_eq!(collect(&g).1, Counts { messages: 1, unknown: 0, rejected: 1 });
        // a flipped payload byte: CRC
        let mut bad = good.clone();
        bad[12] ^= 0x40;
        let (v, c) = collect(&bad);
        assert_eq!(c.rejected, 1);
        assert!(matches!(v[0], Seen::Rejected(Rejection::Crc)));
        // cut short
        let (v, _) = collect(&good[..good.len() - 3]);
        assert!(matches!(v[0], Seen::Rejected(Rejection::Truncated)));
        // 32-bit system ids are not supported
        let mut sysid32 = good.clone();
        sysid32[2] = 0x02;
        assert!(matches!(collect(&sysid32).0[0], Seen::Rejected(Rejection::Unsupported)));
        // a message id outside the dialect: well formed, ignored
        let mut unknown = good.clone();
        unknown[7] = 0x55;
        unknown[8] = 0x55;
        assert!(matches!(collect(&unknown).0[0], Seen::Unknown(0x5555)));
        // every prefix and every single-byte corruption of a frame: no panic
        for n in 0..good.len() {
            collect(&good[..n]);
            for bit in [0x01u8, 0x80] {
                let mut c = good.clone();
                c[n] ^= bit;
                collect(&c);
            }
        }
    }

    #[test]
    fn an_unknown_enum_value_is_a_payload_rejection() {
        let mut e = Encoder::new(1, 1);
        let mut f = e.encode(&heartbeat()).to_vec();
        // HEARTBEAT payload: custom_mode u32, type u8 at offset 4; 250 is no MAV_TYPE
        f[10 + 4] = 250;
        let len = usize::from(f[1]);
        let crc = mavlink::calculate_crc(&f[1..10 + len], MavMessage::extra_crc(0));
        f[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
        assert!(matches!(collect(&f).0[0], Seen::Rejected(Rejection::Payload)));
    }
}
