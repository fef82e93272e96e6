//! Tracker configuration: every parameter, its default and why (`docs/tracker.md` has the
//! derivations). The file `services/tracker/tracker.toml` holds exactly
//! [`TrackerConfig::default`] (tested); every key is optional, unknown keys are errors.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Largest `confirm_window` accepted: the hit history is a `u32` bit mask.
pub const MAX_CONFIRM_WINDOW: u32 = 32;

/// Errors of loading or validating a [`TrackerConfig`].
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The configuration file could not be read.
    #[error("reading tracker config {path}: {source}")]
    Io {
        /// The file that was opened.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The text is not TOML of the [`TrackerConfig`] schema (syntax, unknown key, wrong type).
    #[error("tracker config {origin}: {message}")]
    Parse {
        /// File name (or other origin) of the text.
        origin: String,
        /// The TOML decoder's message (names the key), with its line.
        message: String,
    },
    /// A field holds a value outside its valid range.
    #[error("tracker config {origin}: field `{field}` = {value}: {reason}")]
    Invalid {
        /// File name (or other origin) of the configuration.
        origin: String,
        /// The offending field.
        field: &'static str,
        /// The value found.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
}

/// Parameters of [`crate::Tracker`]. Units are in the names; defaults in
/// [`TrackerConfig::default`] and `docs/tracker.md`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    // --- segmentation -------------------------------------------------------------------
    /// Returns nearer than this are ignored (counted as `too_close`): a scan of zeros means
    /// the sonar head is inside an obstacle, which is not something to track. Metres.
    pub min_range_m: f64,
    /// Two returns on neighbouring beams belong to one cluster when their world points are at
    /// most `max(cluster_gap_m, cluster_gap_beams * r * 1.5 deg)` apart (r: their mean
    /// range). This is the absolute floor, metres.
    pub cluster_gap_m: f64,
    /// The range-proportional part of the gap, in beam arcs at the pair's range: a face seen
    /// at grazing angle g spreads neighbouring returns by one arc / sin g, so 3 arcs join
    /// faces down to about 19 deg of grazing.
    pub cluster_gap_beams: f64,
    /// Neighbouring runs farther apart than the gap still join when they continue one flat
    /// face (a face at a grazing angle spreads its returns beyond the gap): the next return
    /// lies within this distance (along the beam) of the line through the last two points.
    /// Metres; about ten times the sonar's range noise.
    pub face_tolerance_m: f64,
    /// ... provided the step between the two runs is at most this, metres.
    pub max_face_step_m: f64,
    /// Clusters of fewer beams are dropped: every obstacle of the learning maps (sides >= 20 m)
    /// spans >= 6 beams at 120 m, while one-beam clusters are mostly points sliding along a
    /// grazing face (they would look like obstacles moving at the vehicle's speed).
    pub min_cluster_beams: u32,
    /// ... except a cluster on the swath's edge beam (0 or 79), which needs only this many
    /// (at most `min_cluster_beams`). An obstacle closing on a steady bearing just outside
    /// the swath shows one corner on the edge beam, scan after scan: with 1 its uncut end,
    /// the silhouette corner, a point fixed on the body, starts and updates an end track;
    /// with the default (2) it is never tracked (docs/tracker.md, "The swath edge").
    pub edge_min_cluster_beams: u32,
    /// Up to this many neighbouring no-return beams between two returns whose points are
    /// within the gap of one neighbouring pair (`max(cluster_gap_m, cluster_gap_beams * r *
    /// 1.5 deg)`) are a missed return inside one surface: filled in with the interpolated
    /// range (0 = off). A sonar that loses returns (its `dropout_probability`) would otherwise
    /// cut an obstacle into two clusters and move its measurement by half its extent; a real
    /// opening that narrow (4 m up to 51 m range, 9.4 m at 120 m) is no way through anyway.
    pub bridge_missed_beams: u32,
    /// A cluster end whose return is farther than `120 m - far_truncation_margin_m`, next to a
    /// no-return beam, may continue beyond the range limit: it counts as truncated. Metres.
    pub far_truncation_margin_m: f64,

    // --- measurement noise --------------------------------------------------------------
    /// Range noise of one return (1 sigma), metres; set it to the sonar's `range_sigma_m`
    /// when the sonar is noisy (the default covers f32 rounding and small noise).
    pub range_sigma_m: f64,
    /// Floor of the model error of the visible-surface centroid (1 sigma, both axes): end
    /// quantisation and the changing sampling of the faces, metres.
    pub surface_sigma_m: f64,
    /// Model error of the centroid per metre of cluster extent (added in quadrature to
    /// `surface_sigma_m`): a longer visible surface leaves more room for its centroid to move.
    pub surface_sigma_per_extent: f64,
    /// Extra error (1 sigma, both axes) per metre by which a cluster's extent differs from
    /// its track's last extent: a visible surface that grows or shrinks moves its centroid
    /// on the body without the body moving.
    pub extent_change_sigma_per_m: f64,
    /// A cluster whose extent differs from its track's last one by more than this (or by more
    /// than two beam arcs at its range, the quantisation of its two ends) is a new view of the
    /// body (another face, a merged neighbour, a cut): the track is re-anchored
    /// at the measurement (position and its covariance replaced, velocity kept), so the jump
    /// of the reference point is not read as motion. Metres.
    pub reanchor_extent_change_m: f64,
    /// Extra error (1 sigma, both axes, in quadrature) of a truncated cluster (at the swath
    /// edge, next to a nearer return, or at the range limit): its centroid can be off by up to
    /// an obstacle's size, so a truncated cluster barely moves a track and never starts one.
    /// Metres.
    pub truncated_sigma_m: f64,
    /// Error (1 sigma) along the line of sight of a cluster's end point. An end's bearing is
    /// known to within one beam, but not how far the surface runs on behind its last return
    /// (a face seen at a grazing angle spreads neighbouring returns by one arc / sin g, several
    /// metres at 100 m), so a track following an end learns its bearing rate from the ends and
    /// its range rate mostly from whole views. Metres.
    pub end_range_sigma_m: f64,
    /// A track's offsets from its point to the ends of its last whole view let a cluster cut
    /// at one end measure the track's point through the other end, while the same faces are
    /// visible: while the bearing from the sonar to the body has turned by at most this since.
    /// Beyond it the track re-anchors on the uncut end (velocity kept). Degrees.
    pub max_offset_view_change_deg: f64,
    /// Error (1 sigma) across the line of sight of a cluster's end point, in beam arcs at its
    /// range. The silhouette lies within one beam of the last return, but as the view moves
    /// the end steps from beam to beam (a sawtooth, not white noise), so this is larger than
    /// the uniform distribution's 0.29: at 0.5, 1.0 and 1.5 the static learning maps of the
    /// tests gave false-speed p99s of 0.335, 0.302 and 0.293 m/s, and the tracked expert
    /// 61.7, 58.3 and 58.3 % on the validation maps 1000..1060 at 8 kn (within noise).
    pub end_bearing_sigma_beams: f64,

    // --- filter ---------------------------------------------------------------------------
    /// Power spectral density of the white acceleration of the constant-velocity model,
    /// m^2/s^3. Obstacles move at constant velocity (they only bounce at the map edges), so
    /// it is small: over 1 s it adds a velocity variance of 0.02 (sigma 0.14 m/s).
    pub acceleration_psd_m2ps3: f64,
    /// Standard deviation of the velocity of a new track (its mean is zero), m/s: covers the
    /// 4.12 m/s (8 kn) obstacles within 1 sigma.
    pub initial_velocity_sigma_mps: f64,

    // --- association ------------------------------------------------------------------------
    /// Gate on the squared Mahalanobis distance of the innovation (chi-square, 2 degrees of
    /// freedom): 13.8 keeps 99.9 % of consistent measurements.
    pub gate_chi2: f64,
    /// A cluster is also outside a track's gate when it lies farther from the predicted
    /// position than half the larger of their extents plus this, metres (the reference point
    /// can move within the body, not to a neighbouring obstacle).
    pub association_slack_m: f64,

    // --- track management ---------------------------------------------------------------
    /// A tentative track is confirmed after `confirm_hits` hits ...
    pub confirm_hits: u32,
    /// ... within its last `confirm_window` observable scans; a tentative track that has been
    /// observable for `confirm_window` scans without that many hits is deleted.
    pub confirm_window: u32,
    /// ... and once its velocity standard deviation (larger axis) is at most this, m/s: a track
    /// is reported as confirmed only when its velocity means something (a 3-scan velocity from
    /// metre-level centroid jitter does not). Until then it stays tentative.
    pub confirm_velocity_sigma_mps: f64,
    /// A confirmed track is deleted after this many consecutive misses while observable
    /// (inside the swath and not occluded).
    pub delete_misses: u32,
    /// A track not updated for longer than this is deleted, whatever the reason (outside the
    /// swath, occluded, missed), seconds.
    pub max_coast_s: f64,
    /// A tentative track that is not observable (outside the swath, beyond the range limit,
    /// occluded) coasts instead of being deleted while the time since its last update is at
    /// most this, seconds; it is deleted once that time exceeds it. 0 (the default, the
    /// behaviour the committed motion-aware models were measured with) deletes it as soon as
    /// it is not observable, so an obstacle that a tentative track followed and that dips
    /// out of the swath or behind a nearer one for a scan or two comes back as a new track,
    /// with a new id and no velocity. `services/tracker/robust.toml`: 8.
    pub tentative_coast_s: f64,
    /// Association of a track with a cluster cut at one or both ends through its centroid
    /// (the loose gate of a re-anchoring or a hold): the cluster may lie up to
    /// `reanchor_span_factor` times the track's span (the largest extent of any cluster it took,
    /// cut or not: a lower bound of the body's size) from the predicted position, instead of
    /// half the larger extent of the two. A body that reappears from behind an occluder or at
    /// the swath edge shows another part of itself (the other end): its cut cluster lies up to
    /// the body's size from the point the track follows. 0 (the default, today's behaviour)
    /// keeps half the larger extent. `services/tracker/robust.toml`: 1.
    pub reanchor_span_factor: f64,
    /// The distance gate of a track that has not been updated for a while grows by this many
    /// velocity standard deviations (larger axis) times the time it has gone unobserved
    /// (since its last update, less one scan period): its predicted position drifts by its
    /// velocity error times that time. 0 (the default, today's behaviour): no growth.
    /// `services/tracker/robust.toml`: 2.
    pub coast_gate_sigmas: f64,
    /// Whether a track that follows one end of a cut body (`docs/tracker.md`, "Anchor") is
    /// tested for occlusion over the whole span it has shown, on the side of the cut, rather
    /// than over the visible part's radius around that end: the end of a body passing behind
    /// a nearer obstacle sits at the shadow's edge, so the beams around it alone read as
    /// open water and a hidden body counted misses (a tentative track was deleted by the
    /// M-of-N rule while it was hidden). false (the default) is today's behaviour.
    /// `services/tracker/robust.toml`: true.
    pub occlusion_over_span: bool,
    /// A track is observable only if its bearing is at least this far inside the swath edge
    /// (+-60 deg), degrees.
    pub swath_margin_deg: f64,
    /// ... and its range at least this far inside the 120 m limit, metres.
    pub range_margin_m: f64,
    /// A beam occludes a track when its return is nearer than the track's range minus the
    /// track's radius minus this margin, metres.
    pub occlusion_margin_m: f64,
    /// A missed track is occluded (coasts instead of counting a miss) when at least this
    /// fraction of the beams across its extent are occluding, in (0, 1].
    pub occlusion_fraction: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            min_range_m: 0.5,
            cluster_gap_m: 4.0,
            cluster_gap_beams: 3.0,
            face_tolerance_m: 1.0,
            max_face_step_m: 30.0,
            min_cluster_beams: 2,
            edge_min_cluster_beams: 2,
            bridge_missed_beams: 1,
            far_truncation_margin_m: 10.0,
            range_sigma_m: 0.1,
            surface_sigma_m: 0.5,
            surface_sigma_per_extent: 0.05,
            extent_change_sigma_per_m: 1.0,
            reanchor_extent_change_m: 4.5,
            truncated_sigma_m: 10.0,
            end_range_sigma_m: 5.0,
            max_offset_view_change_deg: 10.0,
            end_bearing_sigma_beams: 1.5,
            acceleration_psd_m2ps3: 0.02,
            initial_velocity_sigma_mps: 5.0,
            gate_chi2: 13.8,
            association_slack_m: 5.0,
            confirm_hits: 3,
            confirm_window: 4,
            confirm_velocity_sigma_mps: 0.6,
            delete_misses: 3,
            max_coast_s: 15.0,
            tentative_coast_s: 0.0,
            reanchor_span_factor: 0.0,
            coast_gate_sigmas: 0.0,
            occlusion_over_span: false,
            swath_margin_deg: 1.5,
            range_margin_m: 5.0,
            occlusion_margin_m: 3.0,
            occlusion_fraction: 0.5,
        }
    }
}

impl TrackerConfig {
    /// Reads and validates a configuration file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Io { path: path.display().to_string(), source })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates a configuration from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: TrackerConfig = toml::from_str(text).map_err(|e| {
            let mut message = e.message().trim().replace('\n', " ");
            if let Some(span) = e.span() {
                let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                message = format!("line {line}: {message}");
            }
            ConfigError::Parse { origin: origin.to_string(), message }
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Checks every field: finite, lengths and sigmas positive, counts >= 1, the confirmation
    /// rule satisfiable (`confirm_hits <= confirm_window <= 32`), fractions in (0, 1].
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(ConfigError::Invalid { origin: origin.to_string(), field, value, reason })
        };
        let positive = [
            ("cluster_gap_m", self.cluster_gap_m),
            ("range_sigma_m", self.range_sigma_m),
            ("surface_sigma_m", self.surface_sigma_m),
            ("acceleration_psd_m2ps3", self.acceleration_psd_m2ps3),
            ("initial_velocity_sigma_mps", self.initial_velocity_sigma_mps),
            ("gate_chi2", self.gate_chi2),
            ("association_slack_m", self.association_slack_m),
            ("reanchor_extent_change_m", self.reanchor_extent_change_m),
            ("max_coast_s", self.max_coast_s),
            ("confirm_velocity_sigma_mps", self.confirm_velocity_sigma_mps),
        ];
        for (field, value) in positive {
            if !value.is_finite() || value <= 0.0 {
                return bad(field, value, "must be a finite number > 0");
            }
        }
        let non_negative = [
            ("min_range_m", self.min_range_m),
            ("cluster_gap_beams", self.cluster_gap_beams),
            ("face_tolerance_m", self.face_tolerance_m),
            ("max_face_step_m", self.max_face_step_m),
            ("far_truncation_margin_m", self.far_truncation_margin_m),
            ("surface_sigma_per_extent", self.surface_sigma_per_extent),
            ("truncated_sigma_m", self.truncated_sigma_m),
            ("end_range_sigma_m", self.end_range_sigma_m),
            ("max_offset_view_change_deg", self.max_offset_view_change_deg),
            ("end_bearing_sigma_beams", self.end_bearing_sigma_beams),
            ("extent_change_sigma_per_m", self.extent_change_sigma_per_m),
            ("swath_margin_deg", self.swath_margin_deg),
            ("range_margin_m", self.range_margin_m),
            ("occlusion_margin_m", self.occlusion_margin_m),
            ("tentative_coast_s", self.tentative_coast_s),
            ("reanchor_span_factor", self.reanchor_span_factor),
            ("coast_gate_sigmas", self.coast_gate_sigmas),
        ];
        for (field, value) in non_negative {
            if !value.is_finite() || value < 0.0 {
                return bad(field, value, "must be a finite number >= 0");
            }
        }
        let max_range = f64::from(shared_types::MAX_RANGE_M);
        let below_range = [
            ("min_range_m", self.min_range_m),
            ("far_truncation_margin_m", self.far_truncation_margin_m),
            ("range_margin_m", self.range_margin_m),
        ];
        for (field, value) in below_range {
            if value >= max_range {
                return bad(field, value, "must be below the sonar's 120 m range");
            }
        }
        if self.swath_margin_deg >= shared_types::SWATH_DEG / 2.0 {
            return bad("swath_margin_deg", self.swath_margin_deg, "must be below 60 deg");
        }
        if !(self.occlusion_fraction > 0.0 && self.occlusion_fraction <= 1.0) {
            return bad("occlusion_fraction", self.occlusion_fraction, "must be in (0, 1]");
        }
        let counts = [
            ("min_cluster_beams", self.min_cluster_beams),
            ("edge_min_cluster_beams", self.edge_min_cluster_beams),
            ("confirm_hits", self.confirm_hits),
            ("confirm_window", self.confirm_window),
            ("delete_misses", self.delete_misses),
        ];
        for (field, value) in counts {
            if value == 0 {
                return bad(field, 0.0, "must be >= 1");
            }
        }
        if self.min_cluster_beams as usize > shared_types::BEAM_COUNT {
            return bad(
                "min_cluster_beams",
                f64::from(self.min_cluster_beams),
                "must be at most the 80 beams",
            );
        }
        if self.edge_min_cluster_beams > self.min_cluster_beams {
            return bad(
                "edge_min_cluster_beams",
                f64::from(self.edge_min_cluster_beams),
                "must be at most min_cluster_beams",
            );
        }
        if self.confirm_window > MAX_CONFIRM_WINDOW {
            return bad("confirm_window", f64::from(self.confirm_window), "must be at most 32");
        }
        if self.confirm_hits > self.confirm_window {
            return bad(
                "confirm_hits",
                f64::from(self.confirm_hits),
                "must be at most confirm_window (else no track is ever confirmed)",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_empty_text_gives_it() {
        TrackerConfig::default().validate("default").unwrap();
        assert_eq!(TrackerConfig::from_toml_str("", "empty").unwrap(), TrackerConfig::default());
    }

    #[test]
    fn errors_name_the_field() {
        let e = TrackerConfig::from_toml_str("gate_chi2 = -1.0\n", "t.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "tracker config t.toml: field `gate_chi2` = -1: must be a finite number > 0"
        );
        let e = TrackerConfig::from_toml_str("\ngate = 3.0\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("unknown field `gate`"), "{e}");
        let e = TrackerConfig::from_toml_str("confirm_hits = 5\nconfirm_window = 4\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`confirm_hits`"), "{e}");
        let e = TrackerConfig::from_toml_str("max_coast_s = nan\n", "t").unwrap_err().to_string();
        assert!(e.contains("`max_coast_s`"), "{e}");
        let e = TrackerConfig::from_toml_str("confirm_window = 40\n", "t").unwrap_err();
        assert!(e.to_string().contains("`confirm_window`"), "{e}");
        let e = TrackerConfig::from_toml_str("occlusion_fraction = 0.0\n", "t").unwrap_err();
        assert!(e.to_string().contains("`occlusion_fraction`"), "{e}");
        for bad in ["edge_min_cluster_beams = 3\n", "edge_min_cluster_beams = 0\n"] {
            let e = TrackerConfig::from_toml_str(bad, "t").unwrap_err().to_string();
            assert!(e.contains("`edge_min_cluster_beams`"), "{bad}: {e}");
        }
        let one = TrackerConfig::from_toml_str("edge_min_cluster_beams = 1\n", "t").unwrap();
        assert_eq!(one.edge_min_cluster_beams, 1);
    }
}
