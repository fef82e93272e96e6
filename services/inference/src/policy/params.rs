//! Loading the parameter files of the classical planners (`config/policies/*.toml`): TOML
//! with unknown keys refused, then a range check of every field, so a typo or a NaN is one
//! error naming the file and the field instead of a planner that silently misbehaves.

use std::path::Path;

use serde::de::DeserializeOwned;

/// A policy parameter file could not be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ParamsError {
    /// The file could not be read.
    #[error("cannot read policy parameters {path}: {detail}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        detail: String,
    },
    /// The TOML is malformed, has an unknown key or a value of the wrong type (the message
    /// names the line and key).
    #[error("invalid policy parameters {origin}: {detail}")]
    Parse {
        /// The file (or other origin of the text).
        origin: String,
        /// The decoder's message.
        detail: String,
    },
    /// A field holds a value outside its range (NaN and infinities included).
    #[error("policy parameters {origin}: field `{field}` = {value}: {reason}")]
    Invalid {
        /// The file (or other origin of the text).
        origin: String,
        /// The offending field.
        field: &'static str,
        /// The value found.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
}

/// Parameters that can check their own ranges.
pub trait Validate {
    /// `Ok` when every field is in range; otherwise the first bad field.
    fn validate(&self, origin: &str) -> Result<(), ParamsError>;
}

/// Parses TOML text (`origin` names it in errors) and validates it.
pub fn from_toml_str<T: DeserializeOwned + Validate>(
    text: &str,
    origin: &str,
) -> Result<T, ParamsError> {
    let p: T = toml::from_str(text).map_err(|e| ParamsError::Parse {
        origin: origin.to_string(),
        detail: uuv_dynamics::toml_message(text, &e),
    })?;
    p.validate(origin)?;
    Ok(p)
}

/// Reads, parses and validates a parameter file.
pub fn load<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ParamsError> {
    let text = std::fs::read_to_string(path).map_err(|e| ParamsError::Read {
        path: path.display().to_string(),
        detail: e.to_string(),
    })?;
    from_toml_str(&text, &path.display().to_string())
}

/// Range checks over `(field, value)` pairs: one place for the messages.
pub(crate) struct Checker<'a> {
    pub(crate) origin: &'a str,
}

impl Checker<'_> {
    fn bad(&self, field: &'static str, value: f64, reason: &'static str) -> ParamsError {
        ParamsError::Invalid { origin: self.origin.to_string(), field, value, reason }
    }

    /// Finite and > 0.
    pub(crate) fn positive(&self, field: &'static str, v: f64) -> Result<(), ParamsError> {
        if v.is_finite() && v > 0.0 { Ok(()) } else { Err(self.bad(field, v, "must be > 0")) }
    }

    /// Finite and >= 0.
    pub(crate) fn non_negative(&self, field: &'static str, v: f64) -> Result<(), ParamsError> {
        if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(self.bad(field, v, "must be >= 0")) }
    }

    /// Finite and within `[lo, hi]`; `reason` says the range in words.
    pub(crate) fn within(
        &self,
        field: &'static str,
        v: f64,
        lo: f64,
        hi: f64,
        reason: &'static str,
    ) -> Result<(), ParamsError> {
        if v.is_finite() && v >= lo && v <= hi { Ok(()) } else { Err(self.bad(field, v, reason)) }
    }

    /// A combined condition that failed.
    pub(crate) fn fail(&self, field: &'static str, v: f64, reason: &'static str) -> ParamsError {
        self.bad(field, v, reason)
    }
}
