//! `uuv-lab plot`: the track and yaw figures of a runtime recording (MCAP written by
//! `uuv-supervisor`). Reads the vehicle states and guidance messages (JSON) and the scenario
//! the supervisor stored as MCAP metadata, then writes into `--out`:
//! - `mission.png`: the map with the track, and the commanded yaw change per decision
//!   (fail-safe decisions included), as the paper's Figures 5-7;
//! - `yaw.png`: heading and heading setpoint (heading at decision + yaw change) against time.

use std::path::{Path, PathBuf};

use anyhow::Context;
use plotters::prelude::*;
use uuv_lab::figures::{self, FONT, MissionSeries, TRACK_COLOR};
use uuv_sonar::{Scenario, World};

/// Arguments of `uuv-lab plot`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// MCAP recording of a runtime mission (runs/<stamp>/recording.mcap).
    #[arg(long)]
    pub recording: PathBuf,
    /// Output folder for mission.png and yaw.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Scenario to draw (default: the one stored in the recording).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
}

/// What the figures need from a recording.
#[derive(Debug, Default)]
pub struct RecordingSeries {
    /// Scenario TOML stored by the supervisor.
    pub scenario_toml: Option<String>,
    /// `(time s, x north, y east, heading deg)` of each vehicle state, in order.
    pub states: Vec<(f64, f64, f64, f64)>,
    /// `(time s, yaw change deg, fail-safe)` of each decision actually applied.
    pub guidance: Vec<(f64, f64, bool)>,
}

fn num(v: &serde_json::Value, key: &str, topic: &str) -> anyhow::Result<f64> {
    v[key].as_f64().with_context(|| format!("{topic}: field {key} missing or not a number"))
}

/// Reads the series from an MCAP recording.
pub fn read_recording(path: &Path) -> anyhow::Result<RecordingSeries> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = RecordingSeries::default();
    for rec in mcap::read::LinearReader::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?
    {
        if let mcap::records::Record::Metadata(m) =
            rec.with_context(|| format!("{}: bad record", path.display()))?
            && m.name == "scenario"
        {
            out.scenario_toml = m.metadata.get("toml").cloned();
        }
    }
    let mut last_guidance: Option<(u64, bool)> = None;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?;
    for msg in stream {
        let msg = msg.with_context(|| format!("{}: bad message", path.display()))?;
        let topic = msg.channel.topic.as_str();
        if topic != "uuv/vehicle_state" && topic != "uuv/guidance" {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&msg.data)
            .with_context(|| format!("{}: {topic}: not JSON", path.display()))?;
        if topic == "uuv/vehicle_state" {
            out.states.push((
                num(&v, "sim_time_s", topic)?,
                num(&v, "x_m", topic)?,
                num(&v, "y_m", topic)?,
                num(&v, "psi_deg", topic)?,
            ));
        } else {
            let cycle =
                v["cycle"].as_u64().with_context(|| format!("{topic}: field cycle missing"))?;
            let fail_safe = v["fail_safe"].as_bool().unwrap_or(false);
            let point =
                (num(&v, "sim_time_s", topic)?, num(&v, "yaw_delta_deg", topic)?, fail_safe);
            match last_guidance {
                // A fail-safe replaces the late policy answer of the same cycle; a repeated
                // answer (replayed cycle) replaces the earlier one.
                Some((c, fs)) if c == cycle => {
                    if fail_safe || !fs {
                        if let Some(last) = out.guidance.last_mut() {
                            *last = point;
                        }
                        last_guidance = Some((cycle, fail_safe || fs));
                    }
                }
                _ => {
                    out.guidance.push(point);
                    last_guidance = Some((cycle, fail_safe));
                }
            }
        }
    }
    anyhow::ensure!(!out.states.is_empty(), "{}: no vehicle states recorded", path.display());
    Ok(out)
}

/// Heading and heading setpoint against time.
fn yaw_png(path: &Path, series: &RecordingSeries, caption: &str) -> anyhow::Result<()> {
    figures::check_output(path)?;
    figures::register_font()?;
    let root = BitMapBackend::new(path, (900, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(figures::draw_err)?;
    let heading: Vec<(f64, f64)> = series.states.iter().map(|s| (s.0, s.3)).collect();
    // Setpoint of decision k: heading at the decision + commanded yaw change.
    let mut setpoint = Vec::with_capacity(series.guidance.len());
    for &(t, yaw, _) in &series.guidance {
        if let Some(s) = series.states.iter().find(|s| s.0 >= t) {
            setpoint.push((t, s.3 + yaw));
        }
    }
    let t_max = heading.iter().map(|p| p.0).fold(1.0f64, f64::max);
    let (lo, hi) = heading
        .iter()
        .chain(setpoint.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let pad = ((hi - lo) * 0.1).max(5.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
        .map_err(figures::draw_err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("heading (deg, from north)")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(figures::draw_err)?;
    let blue = RGBColor(30, 90, 200);
    chart
        .draw_series(LineSeries::new(heading, TRACK_COLOR.stroke_width(2)))
        .map_err(figures::draw_err)?
        .label("heading")
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 14, y)], TRACK_COLOR.stroke_width(2))
        });
    chart
        .draw_series(setpoint.iter().map(|&p| Circle::new(p, 3, blue.filled())))
        .map_err(figures::draw_err)?
        .label("setpoint (decision)")
        .legend(move |(x, y)| Circle::new((x + 7, y), 3, blue.filled()));
    let red = RGBColor(200, 30, 30);
    let fail: Vec<(f64, f64)> =
        series.guidance.iter().zip(setpoint.iter()).filter(|(g, _)| g.2).map(|(_, p)| *p).collect();
    if !fail.is_empty() {
        chart
            .draw_series(fail.iter().map(|&p| Cross::new(p, 6, red.stroke_width(2))))
            .map_err(figures::draw_err)?
            .label("fail-safe")
            .legend(move |(x, y)| Cross::new((x + 7, y), 5, red.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, 12))
        .draw()
        .map_err(figures::draw_err)?;
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let series = read_recording(&args.recording)?;
    let scenario = match (&args.scenario, &series.scenario_toml) {
        (Some(p), _) => {
            Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?
        }
        (None, Some(text)) => Scenario::from_toml_str(text, "scenario stored in the recording")?,
        (None, None) => anyhow::bail!(
            "{}: no scenario stored in the recording; pass --scenario",
            args.recording.display()
        ),
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut world = World::new(&scenario);
    world.set_time(0.0);
    let track: Vec<(f64, f64)> = series.states.iter().map(|s| (s.1, s.2)).collect();
    let yaw_deg: Vec<(f64, f64)> = series.guidance.iter().map(|g| (g.0, g.1)).collect();
    let mission = args.out.join("mission.png");
    figures::mission_png(
        &mission,
        &world,
        &[MissionSeries { label: "runtime".into(), color: TRACK_COLOR, track, yaw_deg }],
        &scenario.name,
    )?;
    let yaw = args.out.join("yaw.png");
    yaw_png(&yaw, &series, &format!("{}: heading", scenario.name))?;
    println!("{}\n{}", mission.display(), yaw.display());
    Ok(())
}
