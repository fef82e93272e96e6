//! The ROS 2 messages the bridge speaks, as serde structs whose fields are the `.msg` files'
//! fields in their order: RustDDS serialises them in CDR (little endian, XCDR1, as every ROS 2
//! RMW does), so the structs are the wire layout. A fixed array (`float64[36]`) is a serde
//! tuple (no length on the wire), a sequence (`float32[]`) a `Vec` (a `u32` length first), a
//! `string` a `String` (length including the NUL, then the bytes and the NUL).
//!
//! | ROS 2 type | DDS type name |
//! |---|---|
//! | `builtin_interfaces/msg/Time` | `builtin_interfaces::msg::dds_::Time_` |
//! | `std_msgs/msg/Header` | `std_msgs::msg::dds_::Header_` |
//! | `sensor_msgs/msg/LaserScan` | `sensor_msgs::msg::dds_::LaserScan_` |
//! | `nav_msgs/msg/Odometry` | `nav_msgs::msg::dds_::Odometry_` |
//! | `geometry_msgs/msg/Twist` | `geometry_msgs::msg::dds_::Twist_` |

use serde::de::{SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second (0..1e9).
    pub nanosec: u32,
}

impl Time {
    /// Seconds as `Time` (saturating at the `i32` range; negative and non-finite give 0).
    pub fn from_secs_f64(s: f64) -> Self {
        if !(s.is_finite() && s > 0.0) {
            return Self::default();
        }
        if s >= f64::from(i32::MAX) {
            return Self { sec: i32::MAX, nanosec: 999_999_999 };
        }
        let sec = s.floor();
        let nanosec = (((s - sec) * 1e9).round() as u32).min(999_999_999);
        Self { sec: sec as i32, nanosec }
    }

    /// As seconds.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

/// `sensor_msgs/msg/LaserScan`: beam `i` at `angle_min + i * angle_increment` (radians,
/// counter-clockwise about the frame's z axis, x forward), ranges in metres; REP 117: `+inf`
/// no return within `range_max`, `-inf` closer than `range_min`, NaN an invalid measurement.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LaserScan {
    /// Stamp and frame (`sonar`).
    pub header: Header,
    /// Angle of the first beam, radians.
    pub angle_min: f32,
    /// Angle of the last beam, radians.
    pub angle_max: f32,
    /// Angle between beams, radians.
    pub angle_increment: f32,
    /// Time between beams, seconds.
    pub time_increment: f32,
    /// Time between scans, seconds.
    pub scan_time: f32,
    /// Minimum range, metres.
    pub range_min: f32,
    /// Maximum range, metres.
    pub range_max: f32,
    /// Ranges, metres.
    pub ranges: Vec<f32>,
    /// Intensities (empty: none).
    pub intensities: Vec<f32>,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// z, metres.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s.
    pub angular: Vector3,
}

/// A `float64[36]` covariance (row-major 6x6 over x, y, z, rotation about x, y, z): a fixed
/// array, serialised without a length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut c = [0.0; 36];
                for (i, slot) in c.iter_mut().enumerate() {
                    *slot = seq
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(c))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Covariance.
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// Twist.
    pub twist: Twist,
    /// Covariance.
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`: the pose in `header.frame_id` (`odom`, ENU), the twist in
/// `child_frame_id` (`base_link`, FLU).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The twist's frame.
    pub child_frame_id: String,
    /// Pose.
    pub pose: PoseWithCovariance,
    /// Twist.
    pub twist: TwistWithCovariance,
}

impl ros2_client::Message for LaserScan {}
impl ros2_client::Message for Odometry {}
impl ros2_client::Message for Twist {}

/// A ROS 2 message type: its package and name (`ros2_client::MessageTypeName`), hence its
/// DDS type name `<package>::msg::dds_::<Name>_`.
pub trait RosType {
    /// Package.
    const PACKAGE: &'static str;
    /// Type name.
    const NAME: &'static str;

    /// The DDS type name (what a DDS peer registers: `sensor_msgs::msg::dds_::LaserScan_`).
    fn dds_type_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }
}

impl RosType for LaserScan {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "LaserScan";
}
impl RosType for Odometry {
    const PACKAGE: &'static str = "nav_msgs";
    const NAME: &'static str = "Odometry";
}
impl RosType for Twist {
    const PACKAGE: &'static str = "geometry_msgs";
    const NAME: &'static str = "Twist";
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_are_the_ros2_ones() {
        assert_eq!(LaserScan::dds_type_name(), "sensor_msgs::msg::dds_::LaserScan_");
        assert_eq!(Odometry::dds_type_name(), "nav_msgs::msg::dds_::Odometry_");
        assert_eq!(Twist::dds_type_name(), "geometry_msgs::msg::dds_::Twist_");
        let n = ros2_client::MessageTypeName::new(LaserScan::PACKAGE, LaserScan::NAME);
        assert_eq!(n.dds_msg_type(), LaserScan::dds_type_name());
    }

    #[test]
    fn time_splits_seconds() {
        assert_eq!(Time::from_secs_f64(12.25), Time { sec: 12, nanosec: 250_000_000 });
        assert_eq!(Time::from_secs_f64(f64::NAN), Time::default());
        assert_eq!(Time::from_secs_f64(-3.0), Time::default());
        assert_eq!(Time::from_secs_f64(1e12).sec, i32::MAX);
        let t = Time::from_secs_f64(1_766_200_000.123_456_7);
        assert!((t.as_secs_f64() - 1_766_200_000.123_456_7).abs() < 1e-6);
    }
}
