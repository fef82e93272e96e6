//! The run's decision trace (`trace.csv`): one row per decision with the vehicle state at the
//! decision and the command applied, as decimals for people and as f64 bit patterns (hex) for
//! the bit-for-bit comparison with the in-process mission.

use std::io::Write;
use std::path::Path;

/// One decision of the run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceRow {
    /// Decision cycle.
    pub cycle: u64,
    /// Simulated time, seconds.
    pub time_s: f64,
    /// State at the decision: x, y, psi, u, v, r.
    pub state: [f64; 6],
    /// Commanded yaw change, radians.
    pub yaw_delta_rad: f64,
    /// Commanded speed, m/s.
    pub speed_mps: f64,
    /// Whether the command was the controller's fail-safe.
    pub fail_safe: bool,
    /// Clearance at the decision, metres.
    pub clearance_m: f64,
    /// Distance to the target at the decision, metres.
    pub target_distance_m: f64,
}

const HEADER: &str = "cycle,time_s,x_m,y_m,psi_rad,u_mps,v_mps,r_radps,yaw_delta_rad,speed_mps,fail_safe,clearance_m,target_distance_m,x_bits,y_bits,psi_bits,u_bits,v_bits,r_bits,yaw_delta_bits,speed_bits";

/// Writes `rows` to `path`.
pub fn write_trace(path: &Path, rows: &[TraceRow]) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "{HEADER}")?;
    for r in rows {
        let s = r.state;
        write!(
            f,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.cycle,
            r.time_s,
            s[0],
            s[1],
            s[2],
            s[3],
            s[4],
            s[5],
            r.yaw_delta_rad,
            r.speed_mps,
            u8::from(r.fail_safe),
            r.clearance_m,
            r.target_distance_m
        )?;
        for v in s.iter().chain([r.yaw_delta_rad, r.speed_mps].iter()) {
            write!(f, ",{:016x}", v.to_bits())?;
        }
        writeln!(f)?;
    }
    f.flush()
}

/// Reads a trace written by [`write_trace`]; state and command come from the exact bits.
pub fn read_trace(path: &Path) -> Result<Vec<TraceRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 21 {
            return Err(format!(
                "{}:{}: expected 21 fields, got {}",
                path.display(),
                i + 1,
                f.len()
            ));
        }
        let num = |j: usize| -> Result<f64, String> {
            f[j].parse::<f64>().map_err(|e| format!("{}:{}: field {j}: {e}", path.display(), i + 1))
        };
        let bits = |j: usize| -> Result<f64, String> {
            u64::from_str_radix(f[j], 16)
                .map(f64::from_bits)
                .map_err(|e| format!("{}:{}: field {j}: {e}", path.display(), i + 1))
        };
        rows.push(TraceRow {
            cycle: f[0].parse().map_err(|e| format!("{}:{}: cycle: {e}", path.display(), i + 1))?,
            time_s: num(1)?,
            state: [bits(13)?, bits(14)?, bits(15)?, bits(16)?, bits(17)?, bits(18)?],
            yaw_delta_rad: bits(19)?,
            speed_mps: bits(20)?,
            fail_safe: f[10] == "1",
            clearance_m: num(11)?,
            target_distance_m: num(12)?,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_round_trip_exactly() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("trace.csv");
        let rows = vec![
            TraceRow {
                cycle: 0,
                time_s: 0.0,
                state: [0.1 + 0.2, 1.0 / 3.0, -0.0, f64::MIN_POSITIVE, 1e300, -7.25],
                yaw_delta_rad: 0.1 + 1e-17 * 3.0,
                speed_mps: 2.0,
                fail_safe: false,
                clearance_m: 10.5,
                target_distance_m: 900.0,
            },
            TraceRow { cycle: 1, fail_safe: true, ..Default::default() },
        ];
        write_trace(&p, &rows).expect("write");
        let back = read_trace(&p).expect("read");
        assert_eq!(back.len(), 2);
        for (a, b) in rows.iter().zip(&back) {
            for (x, y) in a.state.iter().zip(&b.state) {
                assert_eq!(x.to_bits(), y.to_bits());
            }
            assert_eq!(a.yaw_delta_rad.to_bits(), b.yaw_delta_rad.to_bits());
            assert_eq!(a.fail_safe, b.fail_safe);
        }
    }
}
