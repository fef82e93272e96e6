//! The Python (`ctypes.Structure`) twins of the bus messages, generated from the Rust types
//! so they cannot drift: [`python_module`] writes `python/uuv_bus/layouts.py`.
//!
//! Each message is described once by [`describe!`], which the compiler checks against the
//! Rust struct: an exhaustive pattern over the struct proves every field is listed (a field
//! added to the struct and not here fails to compile), a typed field accessor proves each
//! field has the declared type, and the offsets and sizes come from `offset_of!` and
//! `size_of`. [`StructLayout::check`] then proves the listed fields tile the struct with no
//! gap (the messages have explicit `_pad` fields), so the `ctypes` struct built from them,
//! with its natural C alignment, has the same offsets and size. The test
//! `layouts_py_is_generated` fails when the committed file differs from what this module
//! generates (regenerate with `cargo run -p shared-types --example py-layouts`).
//!
//! The Python side checks the same figures again when imported (every field's offset and the
//! struct's size against the numbers written here), and iceoryx2 compares type name, size and
//! alignment (not field order or types) when a Python subscriber opens a Rust service.

use core::mem::{align_of, offset_of, size_of};
use std::fmt::Write;

use iceoryx2::prelude::ZeroCopySend;

use crate::ipc::Topic;
use crate::{
    Actuation, BEAM_COUNT, BEAM_SPACING_DEG, CONTROL_RATE_HZ, ClockTick, DECISION_RATE_HZ,
    Guidance, HealthReport, MAX_RANGE_M, MAX_TRACKS, ObstacleTracks, Pose, SWATH_DEG, SonarFrame,
    TrackEstimate, VehicleState, WorldStatus,
};

/// A field type with a `ctypes` spelling.
pub trait CType {
    /// The `ctypes` expression of the type (`ctypes.c_double`, `Pose`, `ctypes.c_float * 80`).
    fn ctype() -> String;
}

macro_rules! prim {
    ($($t:ty => $c:literal),* $(,)?) => {
        $(impl CType for $t {
            fn ctype() -> String {
                $c.to_string()
            }
        })*
    };
}
prim!(u8 => "ctypes.c_uint8", u32 => "ctypes.c_uint32", u64 => "ctypes.c_uint64",
      f32 => "ctypes.c_float", f64 => "ctypes.c_double");

impl<T: CType, const N: usize> CType for [T; N] {
    fn ctype() -> String {
        format!("({} * {N})", T::ctype())
    }
}

impl CType for Pose {
    fn ctype() -> String {
        "Pose".to_string()
    }
}

impl CType for TrackEstimate {
    fn ctype() -> String {
        "TrackEstimate".to_string()
    }
}

/// One field of a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldLayout {
    /// Field name, as in Rust.
    pub name: &'static str,
    /// Byte offset (`offset_of!`).
    pub offset: usize,
    /// Byte size of the field's type.
    pub size: usize,
    /// The `ctypes` expression of its type.
    pub ctype: String,
}

/// One message struct as the Rust compiler lays it out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StructLayout {
    /// Struct name (`VehicleState`).
    pub name: &'static str,
    /// iceoryx2 type name (`uuv::VehicleState`, from `#[type_name]`).
    pub type_name: &'static str,
    /// `size_of`.
    pub size: usize,
    /// `align_of`.
    pub align: usize,
    /// Fields in declaration order.
    pub fields: Vec<FieldLayout>,
}

/// Why a layout cannot be expressed as a gap-free `ctypes.Structure`.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("{name}: {why}")]
pub struct LayoutError {
    /// Struct name.
    pub name: &'static str,
    /// What is wrong.
    pub why: String,
}

impl StructLayout {
    /// Checks that the fields follow each other with no gap and end at the struct's size, so
    /// a `ctypes.Structure` of the same fields (natural C alignment) has the same layout.
    pub fn check(&self) -> Result<(), LayoutError> {
        let mut at = 0;
        for f in &self.fields {
            if f.offset != at {
                return Err(LayoutError {
                    name: self.name,
                    why: format!(
                        "field {} at offset {} but previous field ends at {at}: implicit padding",
                        f.name, f.offset
                    ),
                });
            }
            at = f.offset + f.size;
        }
        if at != self.size {
            return Err(LayoutError {
                name: self.name,
                why: format!("fields end at {at}, struct size is {}: trailing padding", self.size),
            });
        }
        Ok(())
    }
}

/// The size of the type a field accessor returns.
fn size_of_field<S, F>(_: fn(&S) -> &F) -> usize {
    size_of::<F>()
}

/// The `ctypes` spelling of the type a field accessor returns.
fn ctype_of_field<S, F: CType>(_: fn(&S) -> &F) -> String {
    F::ctype()
}

/// The [`StructLayout`] of `$t`, whose fields (all of them, in order) are `$f: $ft`.
macro_rules! describe {
    ($t:ident { $($f:ident : $ft:ty),* $(,)? }) => {{
        // Compile-time proof that every field is listed: this pattern is exhaustive.
        #[allow(dead_code)]
        fn exhaustive(v: &$t) {
            let $t { $($f: _),* } = v;
        }
        StructLayout {
            name: stringify!($t),
            // SAFETY: reads the constant name given by `#[type_name]`; no layout claim made.
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$(FieldLayout {
                name: stringify!($f),
                offset: offset_of!($t, $f),
                // The accessor's declared type proves the field has type `$ft`.
                size: size_of_field::<$t, $ft>(|s: &$t| &s.$f),
                ctype: ctype_of_field::<$t, $ft>(|s: &$t| &s.$f),
            }),*],
        }
    }};
}

/// Every message type of the bus, nested types first.
pub fn layouts() -> Vec<StructLayout> {
    vec![
        describe!(Pose { x_m: f64, y_m: f64, psi_rad: f64 }),
        describe!(VehicleState {
            cycle: u64,
            tick: u32,
            _pad: u32,
            sim_time_s: f64,
            x_m: f64,
            y_m: f64,
            psi_rad: f64,
            u_mps: f64,
            v_mps: f64,
            r_radps: f64,
        }),
        describe!(SonarFrame {
            cycle: u64,
            sim_time_s: f64,
            pose: Pose,
            ranges_m: [f32; BEAM_COUNT],
        }),
        describe!(Guidance {
            cycle: u64,
            sim_time_s: f64,
            yaw_delta_rad: f64,
            speed_mps: f64,
            compute_ns: u64,
            policy: u32,
            fail_safe: u8,
            _pad: [u8; 3],
        }),
        describe!(Actuation {
            cycle: u64,
            tick: u32,
            fail_safe: u8,
            _pad: [u8; 3],
            sim_time_s: f64,
            tau_u_n: f64,
            tau_r_nm: f64,
        }),
        describe!(ClockTick {
            cycle: u64,
            sim_time_s: f64,
            budget_ns: u64,
            mode: u32,
            stop: u8,
            _pad: [u8; 3],
        }),
        describe!(WorldStatus {
            cycle: u64,
            sim_time_s: f64,
            clearance_m: f64,
            target_distance_m: f64,
            collision: u8,
            out_of_map: u8,
            target_reached: u8,
            _pad: [u8; 5],
        }),
        describe!(HealthReport {
            role: u32,
            state: u32,
            pid: u32,
            wakes: u32,
            seq: u64,
            cycle: u64,
            last_step_ns: u64,
            rejected_inputs: u64,
            deadline_misses: u64,
        }),
        describe!(TrackEstimate {
            id: u32,
            status: u32,
            x_m: f64,
            y_m: f64,
            vx_mps: f64,
            vy_mps: f64,
            covariance: [[f64; 4]; 4],
            age_s: f64,
            time_since_update_s: f64,
            hits: u32,
            misses: u32,
            extent_m: f64,
            radius_m: f64,
        }),
        describe!(ObstacleTracks {
            cycle: u64,
            scan: u64,
            time_s: f64,
            pose: Pose,
            rejected_beams_total: u64,
            count: u32,
            rejected_beams: u32,
            clusters: u32,
            dropped_clusters: u32,
            tracks: [TrackEstimate; MAX_TRACKS],
        }),
    ]
}

/// The data topics with their service names and message struct names.
pub fn topics() -> Vec<(&'static str, &'static str)> {
    let ty = |t: Topic| match t {
        Topic::Clock => "ClockTick",
        Topic::VehicleState => "VehicleState",
        Topic::SonarFrame => "SonarFrame",
        Topic::Guidance => "Guidance",
        Topic::Actuation => "Actuation",
        Topic::WorldStatus => "WorldStatus",
        Topic::ObstacleTracks => "ObstacleTracks",
        Topic::Health(_) => "HealthReport",
    };
    Topic::DATA.iter().map(|t| (t.name(), ty(*t))).collect()
}

/// The text of `python/uuv_bus/layouts.py`.
pub fn python_module() -> Result<String, LayoutError> {
    let all = layouts();
    let mut s = String::new();
    let w = &mut s;
    // writing to a String cannot fail
    let _ = writeln!(
        w,
        "# GENERATED by `cargo run -p shared-types --example py-layouts` from the Rust types of\n\
         # shared-types (src/py_layouts.rs); do not edit. The test `layouts_py_is_generated`\n\
         # fails when this file differs from what the Rust types give.\n\
         \"\"\"ctypes twins of the bus messages (`#[repr(C)]` structs of shared-types).\"\"\"\n\n\
         import ctypes\n"
    );
    let _ = writeln!(w, "BEAM_COUNT = {BEAM_COUNT}");
    let _ = writeln!(w, "BEAM_SPACING_DEG = {BEAM_SPACING_DEG:?}");
    let _ = writeln!(w, "SWATH_DEG = {SWATH_DEG:?}");
    let _ = writeln!(w, "MAX_RANGE_M = {MAX_RANGE_M:?}");
    let _ = writeln!(w, "MAX_TRACKS = {MAX_TRACKS}");
    let _ = writeln!(w, "DECISION_RATE_HZ = {DECISION_RATE_HZ:?}");
    let _ = writeln!(w, "CONTROL_RATE_HZ = {CONTROL_RATE_HZ:?}");
    for l in &all {
        l.check()?;
        let _ = writeln!(w, "\n\nclass {}(ctypes.Structure):", l.name);
        let _ = writeln!(
            w,
            "    \"\"\"`{}`: {} bytes, align {}.\"\"\"\n",
            l.type_name, l.size, l.align
        );
        let _ = writeln!(w, "    _fields_ = [");
        for f in &l.fields {
            let _ = writeln!(w, "        (\"{}\", {}),", f.name, f.ctype);
        }
        let _ = writeln!(w, "    ]");
        let _ = writeln!(w, "    # (field, offset, size) as the Rust compiler lays them out");
        let _ = writeln!(w, "    RUST_LAYOUT = (");
        for f in &l.fields {
            let _ = writeln!(w, "        (\"{}\", {}, {}),", f.name, f.offset, f.size);
        }
        let _ = writeln!(w, "    )");
        let _ = writeln!(w, "    RUST_SIZE = {}", l.size);
        let _ = writeln!(w, "    RUST_ALIGN = {}\n", l.align);
        let _ = writeln!(w, "    @staticmethod");
        let _ = writeln!(w, "    def type_name() -> str:");
        let _ = writeln!(w, "        \"\"\"The iceoryx2 type name of the Rust type.\"\"\"");
        let _ = writeln!(w, "        return \"{}\"", l.type_name);
    }
    let _ = writeln!(
        w,
        "\n\n# service name -> message type, the data topics of a run (shared_types::ipc::Topic)"
    );
    let _ = writeln!(w, "TOPICS = {{");
    for (name, ty) in topics() {
        let _ = writeln!(w, "    \"{name}\": {ty},");
    }
    let _ = writeln!(w, "}}");
    let names: Vec<String> = all.iter().map(|l| l.name.to_string()).collect();
    let _ = writeln!(w, "\nMESSAGES = ({},)", names.join(", "));
    let _ = writeln!(
        w,
        "\n\ndef check_layouts() -> None:\n    \
         \"\"\"Raises if ctypes lays any message out differently from the Rust compiler.\"\"\"\n    \
         for m in MESSAGES:\n        \
         if ctypes.sizeof(m) != m.RUST_SIZE or ctypes.alignment(m) != m.RUST_ALIGN:\n            \
         raise TypeError(f\"{{m.__name__}}: ctypes size/align {{ctypes.sizeof(m)}}/{{ctypes.alignment(m)}}, Rust {{m.RUST_SIZE}}/{{m.RUST_ALIGN}}\")\n        \
         for name, offset, size in m.RUST_LAYOUT:\n            \
         f = getattr(m, name)\n            \
         if (f.offset, f.size) != (offset, size):\n                \
         raise TypeError(f\"{{m.__name__}}.{{name}}: ctypes offset/size {{f.offset}}/{{f.size}}, Rust {{offset}}/{{size}}\")\n\n\n\
         check_layouts()"
    );
    Ok(s)
}

/// Path of the generated module, relative to the workspace root.
pub const LAYOUTS_PY: &str = "python/uuv_bus/layouts.py";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_message_tiles_without_implicit_padding() {
        for l in layouts() {
            l.check().unwrap_or_else(|e| panic!("{e}"));
            assert!(!l.fields.is_empty());
            assert!(l.type_name.starts_with("uuv::"), "{}: {}", l.name, l.type_name);
        }
    }

    #[test]
    fn a_gap_is_reported_with_the_field() {
        let mut l = describe!(Pose { x_m: f64, y_m: f64, psi_rad: f64 });
        l.fields.remove(1);
        let e = l.check().expect_err("gap");
        assert!(e.to_string().contains("psi_rad at offset 16"), "{e}");
        let mut l = describe!(Pose { x_m: f64, y_m: f64, psi_rad: f64 });
        l.size += 8;
        assert!(l.check().expect_err("tail").to_string().contains("trailing"));
    }

    #[test]
    fn sonar_frame_layout_is_as_the_compiler_says() {
        let l = layouts().into_iter().find(|l| l.name == "SonarFrame").expect("SonarFrame");
        let r = l.fields.iter().find(|f| f.name == "ranges_m").expect("ranges");
        assert_eq!((r.offset, r.size), (40, 4 * BEAM_COUNT));
        assert_eq!(r.ctype, "(ctypes.c_float * 80)");
        assert_eq!(l.size, size_of::<SonarFrame>());
        assert_eq!(l.type_name, "uuv::SonarFrame");
    }

    /// The committed `python/uuv_bus/layouts.py` is exactly what the Rust types give.
    #[test]
    fn layouts_py_is_generated() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(LAYOUTS_PY);
        let want = python_module().expect("layouts");
        let got =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            got == want,
            "{} is out of date with the Rust message types: run \
             `cargo run -p shared-types --example py-layouts`",
            path.display()
        );
    }
}
