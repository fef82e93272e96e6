//! Piecewise-constant thrust tables (CSV `t,tau_u,tau_r`) and their integration into a state
//! trace (CSV `t,x,y,psi,u,v,r`): the logic behind `uuv-lab dynamics`.
//!
//! Row `i` holds from `t_i` until `t_{i+1}`; the trace has one state per row, the state at
//! `t_i` (the first is the initial state). Parsing is strict (exact header, three columns,
//! finite numbers, strictly increasing time) and every error names the origin, the 1-based
//! line and the column, because the table is typed by hand.

use std::fmt::Write as _;

use crate::{State, Thrust, VehicleParams, integrate};

/// The header line a thrust table must start with.
pub const THRUST_HEADER: &str = "t,tau_u,tau_r";
/// The header line of a state trace.
pub const TRACE_HEADER: &str = "t,x,y,psi,u,v,r";

/// One row of a thrust table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustRow {
    /// Time from which this thrust holds, s.
    pub t: f64,
    /// The thrust held until the next row.
    pub thrust: Thrust,
}

/// A parse error in a thrust table.
#[derive(Debug, thiserror::Error)]
pub enum ThrustTableError {
    /// The first line is not `t,tau_u,tau_r`.
    #[error("{origin}:1: header must be `{THRUST_HEADER}`, found `{found}`")]
    Header {
        /// Origin (file name) of the table.
        origin: String,
        /// The header that was found.
        found: String,
    },
    /// A data line does not have exactly three comma-separated fields.
    #[error("{origin}:{line}: expected 3 columns (t,tau_u,tau_r), found {found}")]
    ColumnCount {
        /// Origin (file name) of the table.
        origin: String,
        /// 1-based line number.
        line: usize,
        /// Number of fields found.
        found: usize,
    },
    /// A field is not a number.
    #[error("{origin}:{line}: column `{column}`: `{text}` is not a number")]
    BadNumber {
        /// Origin (file name) of the table.
        origin: String,
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: &'static str,
        /// The offending text.
        text: String,
    },
    /// A field is NaN or infinite.
    #[error("{origin}:{line}: column `{column}`: value `{text}` is not finite")]
    NotFinite {
        /// Origin (file name) of the table.
        origin: String,
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: &'static str,
        /// The offending text.
        text: String,
    },
    /// Time does not strictly increase from the previous row.
    #[error("{origin}:{line}: column `t`: {t} is not greater than the previous row's {previous}")]
    NonIncreasingTime {
        /// Origin (file name) of the table.
        origin: String,
        /// 1-based line number.
        line: usize,
        /// This row's time.
        t: f64,
        /// The previous row's time.
        previous: f64,
    },
    /// The table has a header but no data rows.
    #[error("{origin}: no data rows after the header")]
    Empty {
        /// Origin (file name) of the table.
        origin: String,
    },
}

const COLUMNS: [&str; 3] = ["t", "tau_u", "tau_r"];

/// Parses a thrust table. Blank lines are skipped; fields may carry surrounding spaces.
pub fn parse_thrust_table(text: &str, origin: &str) -> Result<Vec<ThrustRow>, ThrustTableError> {
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l).unwrap_or("");
    let normalized: String = header.split(',').map(str::trim).collect::<Vec<_>>().join(",");
    if normalized.trim_start_matches('\u{feff}') != THRUST_HEADER {
        return Err(ThrustTableError::Header {
            origin: origin.to_string(),
            found: header.to_string(),
        });
    }
    let mut rows: Vec<ThrustRow> = Vec::new();
    for (index, raw) in lines {
        let line = index + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = raw.split(',').map(str::trim).collect();
        if fields.len() != 3 {
            return Err(ThrustTableError::ColumnCount {
                origin: origin.to_string(),
                line,
                found: fields.len(),
            });
        }
        let mut values = [0.0f64; 3];
        for (k, field) in fields.iter().enumerate() {
            let value: f64 = field.parse().map_err(|_| ThrustTableError::BadNumber {
                origin: origin.to_string(),
                line,
                column: COLUMNS[k],
                text: field.to_string(),
            })?;
            if !value.is_finite() {
                return Err(ThrustTableError::NotFinite {
                    origin: origin.to_string(),
                    line,
                    column: COLUMNS[k],
                    text: field.to_string(),
                });
            }
            values[k] = value;
        }
        if let Some(previous) = rows.last()
            && values[0] <= previous.t
        {
            return Err(ThrustTableError::NonIncreasingTime {
                origin: origin.to_string(),
                line,
                t: values[0],
                previous: previous.t,
            });
        }
        rows.push(ThrustRow {
            t: values[0],
            thrust: Thrust { tau_u: values[1], tau_r: values[2] },
        });
    }
    if rows.is_empty() {
        return Err(ThrustTableError::Empty { origin: origin.to_string() });
    }
    Ok(rows)
}

/// Integrates a thrust table from `initial` (the state at the first row's time): returns one
/// `(t, state)` per row. Each row's thrust (saturated by the model) holds until the next row.
pub fn run_thrust_table(
    p: &VehicleParams,
    rows: &[ThrustRow],
    initial: State,
) -> Vec<(f64, State)> {
    let mut out = Vec::with_capacity(rows.len());
    let mut state = initial;
    for (i, row) in rows.iter().enumerate() {
        if i > 0 {
            let prev = &rows[i - 1];
            state = integrate(p, &state, prev.thrust, row.t - prev.t);
        }
        out.push((row.t, state));
    }
    out
}

/// Formats a state trace as CSV with header [`TRACE_HEADER`] (full `f64` precision).
pub fn format_trace(trace: &[(f64, State)]) -> String {
    let mut text = String::with_capacity(64 * (trace.len() + 1));
    text.push_str(TRACE_HEADER);
    text.push('\n');
    for (t, s) in trace {
        let _ = writeln!(text, "{t},{},{},{},{},{},{}", s.x, s.y, s.psi, s.u, s.v, s.r);
    }
    text
}
