//! The project's shared figure code (plotters, bitmap backend, the committed DejaVu Sans font).
//!
//! Maps are drawn north up: the horizontal axis is y (east), the vertical axis x (north),
//! both in metres with equal scale. [`map_chart`] builds such a chart on any drawing area,
//! [`draw_map`] draws a world into it (obstacles at the world's current time, velocity
//! arrows, start and target), and callers overlay their own series in plot coordinates
//! `(y, x)`, e.g. with [`draw_track`]. [`map_png`] and [`map_png_with`] do all of it into a PNG.
//!
//! ```no_run
//! use uuv_lab::figures;
//! use uuv_sonar::{scenario::learning_map, world::World};
//! let world = World::new(&learning_map(30, 1));
//! figures::map_png_with(std::path::Path::new("map.png"), &world, "learning map", |chart| {
//!     let track = [(100.0, 400.0), (600.0, 420.0), (1100.0, 400.0)]; // (x north, y east)
//!     figures::draw_track(chart, &track, figures::TRACK_COLOR, "track")
//! })
//! .unwrap();
//! ```

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;
use uuv_sonar::scenario::MapSpec;
use uuv_sonar::world::World;

/// The committed font (DejaVu Sans, see `assets/fonts/DejaVu-LICENSE.txt`).
pub static FONT_BYTES: &[u8] =
    include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/fonts/DejaVuSans.ttf"));

/// Font family name every figure uses.
pub const FONT: &str = "sans-serif";
/// Fill of static obstacles.
pub const STATIC_COLOR: RGBColor = RGBColor(110, 110, 120);
/// Fill of moving obstacles.
pub const MOVING_COLOR: RGBColor = RGBColor(230, 150, 60);
/// Velocity arrows.
pub const ARROW_COLOR: RGBColor = RGBColor(170, 40, 20);
/// Start marker.
pub const START_COLOR: RGBColor = RGBColor(30, 90, 200);
/// Target circle.
pub const TARGET_COLOR: RGBColor = RGBColor(20, 150, 60);
/// Default colour for a vehicle track.
pub const TRACK_COLOR: RGBColor = RGBColor(200, 20, 120);
/// Velocity arrows show this many seconds of motion.
pub const ARROW_SECONDS: f64 = 10.0;

/// A map chart: plot coordinates are `(y east, x north)` in metres.
pub type MapChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Errors of drawing a figure.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// The committed font could not be registered.
    #[error("cannot register the figure font: {0}")]
    Font(String),
    /// The backend failed to draw or to write the file.
    #[error("drawing failed: {0}")]
    Draw(String),
    /// The output file cannot be written (its folder does not exist).
    #[error("{path}: cannot write figure: {reason}")]
    Output {
        /// The output path.
        path: String,
        /// Why.
        reason: String,
    },
}

/// Converts a plotters error.
pub fn draw_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> FigureError {
    FigureError::Draw(e.to_string())
}

/// Writes a finished figure to its file.
fn present<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    path: &Path,
) -> Result<(), FigureError> {
    root.present().map_err(|e| FigureError::Output {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// Draws the legend of a chart's labelled series, in the one style of every figure.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font_px: u32,
) -> Result<(), FigureError> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, font_px))
        .draw()
        .map_err(draw_err)
}

/// Registers the committed font under [`FONT`] (once per process; later calls are free).
pub fn register_font() -> Result<(), FigureError> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
            .map_err(|_| "DejaVuSans.ttf is not a valid font".to_string())
    })
    .clone()
    .map_err(FigureError::Font)
}

/// Plot coordinates of a world point: `(y east, x north)`.
pub fn plot_xy(x_north_m: f64, y_east_m: f64) -> (f64, f64) {
    (y_east_m, x_north_m)
}

/// Pixel size of a map PNG whose plot area is `plot_width_px` wide with equal axis scales.
pub fn map_png_size(map: &MapSpec, plot_width_px: u32) -> (u32, u32) {
    let plot_h = (plot_width_px as f64 * map.height_m / map.width_m).round() as u32;
    // Margins: left label area 70 + margin, bottom 50, caption ~40, right margin, legend.
    (plot_width_px + 100, plot_h + 110)
}

/// Builds a north-up map chart with axes in metres on `area`.
pub fn map_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    map: &MapSpec,
    caption: &str,
) -> Result<MapChart<'a, DB>, FigureError>
where
    DB::ErrorType: 'static,
{
    register_font()?;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..map.width_m, 0.0..map.height_m)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("y east (m)")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .y_desc("x north (m)")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(draw_err)?;
    Ok(chart)
}

/// A polygon approximating a circle in plot coordinates.
fn circle_points(cx_north: f64, cy_east: f64, r: f64) -> Vec<(f64, f64)> {
    (0..48)
        .map(|k| {
            let a = k as f64 / 48.0 * std::f64::consts::TAU;
            plot_xy(cx_north + r * a.cos(), cy_east + r * a.sin())
        })
        .collect()
}

/// Draws `world` (at its current time) into `chart`: obstacles as filled polygons (static
/// grey, moving orange with an arrow showing [`ARROW_SECONDS`] of motion), the start as a
/// triangle pointing along the start heading, and the target circle. Adds legend entries;
/// call `chart.configure_series_labels()` after your own series to show them.
pub fn draw_map<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    world: &World,
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    let n = world.obstacle_count();
    let polygon = |i: usize| -> Vec<(f64, f64)> {
        world.obstacle_vertices(i).iter().map(|p| plot_xy(p[0], p[1])).collect()
    };
    let moving = |i: usize| world.obstacle_velocity(i) != [0.0, 0.0];
    let statics: Vec<usize> = (0..n).filter(|&i| !moving(i)).collect();
    let movers: Vec<usize> = (0..n).filter(|&i| moving(i)).collect();
    if !statics.is_empty() {
        chart
            .draw_series(statics.iter().map(|&i| Polygon::new(polygon(i), STATIC_COLOR.filled())))
            .map_err(draw_err)?
            .label("static obstacle")
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], STATIC_COLOR.filled()));
    }
    if !movers.is_empty() {
        chart
            .draw_series(movers.iter().map(|&i| Polygon::new(polygon(i), MOVING_COLOR.filled())))
            .map_err(draw_err)?
            .label(format!("moving obstacle (arrow: {ARROW_SECONDS:.0} s)"))
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], MOVING_COLOR.filled()));
        let style = ARROW_COLOR.stroke_width(2);
        for &i in &movers {
            let c = world.obstacle_centroid(i);
            let v = world.obstacle_velocity(i);
            let tip = [c[0] + v[0] * ARROW_SECONDS, c[1] + v[1] * ARROW_SECONDS];
            let len = v[0].hypot(v[1]) * ARROW_SECONDS;
            let (ux, uy) = (v[0] * ARROW_SECONDS / len, v[1] * ARROW_SECONDS / len);
            let head = (0.35 * len).min(12.0);
            let side = |sgn: f64| {
                let (s, co) = (sgn * 0.45f64).sin_cos();
                let (bx, by) = (-(ux * co - uy * s), -(ux * s + uy * co));
                plot_xy(tip[0] + head * bx, tip[1] + head * by)
            };
            let lines = [
                vec![plot_xy(c[0], c[1]), plot_xy(tip[0], tip[1])],
                vec![side(1.0), plot_xy(tip[0], tip[1]), side(-1.0)],
            ];
            for l in lines {
                chart.draw_series(std::iter::once(PathElement::new(l, style))).map_err(draw_err)?;
            }
        }
    }

    let s = world.scenario();
    let t = &s.target;
    chart
        .draw_series(std::iter::once(Polygon::new(
            circle_points(t.x_m, t.y_m, t.radius_m),
            TARGET_COLOR.mix(0.35).filled(),
        )))
        .map_err(draw_err)?
        .label(format!("target (r {} m)", t.radius_m))
        .legend(|(x, y)| Circle::new((x + 7, y), 5, TARGET_COLOR.filled()));
    let mut ring = circle_points(t.x_m, t.y_m, t.radius_m);
    ring.push(ring[0]);
    chart
        .draw_series(std::iter::once(PathElement::new(ring, TARGET_COLOR.stroke_width(2))))
        .map_err(draw_err)?;

    let st = &s.start;
    let psi = st.heading_deg.to_radians();
    let (sp, cp) = psi.sin_cos();
    let (l, w) = (28.0, 11.0);
    let pt = |ahead: f64, right: f64| {
        plot_xy(st.x_m + ahead * cp - right * sp, st.y_m + ahead * sp + right * cp)
    };
    chart
        .draw_series(std::iter::once(Polygon::new(
            vec![pt(l * 0.6, 0.0), pt(-l * 0.4, w), pt(-l * 0.4, -w)],
            START_COLOR.filled(),
        )))
        .map_err(draw_err)?
        .label(format!("start (heading {} deg)", st.heading_deg))
        .legend(|(x, y)| {
            Polygon::new(
                vec![(x + 7, y - 6), (x + 13, y + 5), (x + 1, y + 5)],
                START_COLOR.filled(),
            )
        });
    Ok(())
}

/// Draws a track given as `(x north, y east)` points, with a legend label.
pub fn draw_track<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    points: &[(f64, f64)],
    color: RGBColor,
    label: &str,
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    chart
        .draw_series(LineSeries::new(
            points.iter().map(|&(x, y)| plot_xy(x, y)),
            color.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2)));
    Ok(())
}

/// Draws the map of `world` into a PNG at `path`.
pub fn map_png(path: &Path, world: &World, caption: &str) -> Result<(), FigureError> {
    map_png_with(path, world, caption, |_| Ok(()))
}

/// Draws the map of `world` into a PNG at `path`, then lets `overlay` add series (in plot
/// coordinates `(y, x)`; see [`plot_xy`], [`draw_track`]) before the legend is drawn.
pub fn map_png_with<F>(
    path: &Path,
    world: &World,
    caption: &str,
    overlay: F,
) -> Result<(), FigureError>
where
    F: FnOnce(&mut MapChart<'_, BitMapBackend<'_>>) -> Result<(), FigureError>,
{
    check_output(path)?;
    let size = map_png_size(world.map(), 600);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    {
        let mut chart = map_chart(&root, world.map(), caption)?;
        draw_map(&mut chart, world)?;
        overlay(&mut chart)?;
        legend(&mut chart, SeriesLabelPosition::UpperRight, 13)?;
    }
    present(&root, path)?;
    Ok(())
}

/// Fails early (with the path named) when the output folder does not exist.
pub fn check_output(path: &Path) -> Result<(), FigureError> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(p) = parent
        && !p.is_dir()
    {
        return Err(FigureError::Output {
            path: path.display().to_string(),
            reason: format!("folder {} does not exist", p.display()),
        });
    }
    Ok(())
}

/// One mission drawn by [`mission_png`]: its track and its yaw-change curve.
#[derive(Debug, Clone)]
pub struct MissionSeries {
    /// Legend label (e.g. the policy name).
    pub label: String,
    /// Colour of the track and the yaw curve.
    pub color: RGBColor,
    /// Track points `(x north, y east)`, metres.
    pub track: Vec<(f64, f64)>,
    /// Yaw change per decision `(time s, yaw change deg)`.
    pub yaw_deg: Vec<(f64, f64)>,
}

/// The paper's Figures 5-7 layout: the map (obstacles at the world's current time, usually
/// t = 0, with velocity arrows) with each mission's track on the left, and the commanded yaw
/// change per decision against time on the right.
pub fn mission_png(
    path: &Path,
    world: &World,
    series: &[MissionSeries],
    caption: &str,
) -> Result<(), FigureError> {
    check_output(path)?;
    register_font()?;
    let (map_w, map_h) = map_png_size(world.map(), 520);
    let yaw_w = 620;
    let root = BitMapBackend::new(path, (map_w + yaw_w, map_h)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let (left, right) = root.split_horizontally(map_w);
    {
        let mut chart = map_chart(&left, world.map(), &format!("{caption}: track"))?;
        draw_map(&mut chart, world)?;
        for s in series {
            draw_track(&mut chart, &s.track, s.color, &s.label)?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
    }
    {
        let t_max =
            series.iter().flat_map(|s| s.yaw_deg.iter().map(|p| p.0)).fold(1.0f64, f64::max);
        let y_abs =
            series.iter().flat_map(|s| s.yaw_deg.iter().map(|p| p.1.abs())).fold(5.0f64, f64::max)
                * 1.1;
        let mut chart = ChartBuilder::on(&right)
            .caption(format!("{caption}: yaw change"), (FONT, 20))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, -y_abs..y_abs)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("commanded yaw change (deg)")
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()
            .map_err(draw_err)?;
        for s in series {
            let c = s.color;
            chart
                .draw_series(LineSeries::new(s.yaw_deg.iter().copied(), c.stroke_width(2)))
                .map_err(draw_err)?
                .label(s.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 14, y)], c.stroke_width(2))
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
    }
    present(&root, path)?;
    Ok(())
}

// ---- Training and evaluation figures (training / evaluation engineer) ----

/// The loss curves of a training run, like the paper's Figure 3: (a) training-batch MSE and
/// (b) test-set MSE against the iteration, log scale. `rows` are
/// `(iteration, train_mse, test_mse)`; non-finite or non-positive values are skipped.
pub fn training_curves_png(
    path: &Path,
    rows: &[(u64, f64, f64)],
    caption: &str,
) -> Result<(), FigureError> {
    let root = two_panels(path)?;
    let (left, right) = root.split_horizontally(600);
    let max_it = rows.iter().map(|r| r.0).max().unwrap_or(1).max(1) as f64;
    type Get = fn(&(u64, f64, f64)) -> f64;
    let panels: [(&DrawingArea<_, Shift>, &str, RGBColor, Get); 2] = [
        (&left, "(a) training MSE (batch, dropout on)", RGBColor(30, 90, 200), |r| r.1),
        (&right, "(b) test MSE (whole test split)", RGBColor(200, 40, 40), |r| r.2),
    ];
    for (area, title, color, get) in panels {
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.0 as f64, get(r)))
            .filter(|p| p.1.is_finite() && p.1 > 0.0)
            .collect();
        let lo = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let hi = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if pts.is_empty() { (1e-3, 1.0) } else { (lo * 0.8, hi * 1.25) };
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{title} - {caption}"), (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..max_it, (lo..hi).log_scale())
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .y_desc("MSE (normalised outputs)")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 14))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(draw_err)?;
        chart.draw_series(LineSeries::new(pts, color.stroke_width(2))).map_err(draw_err)?;
    }
    present(&root, path)?;
    Ok(())
}

/// The learning curves of a DRL run (`uuv-lab train-drl`): (a) the return of every training
/// episode with its 50-episode moving mean, (b) the success rate in percent: the training
/// episodes' (epsilon-greedy, last 50) and the greedy validation's. Points are `(episode, value)`.
pub fn drl_curves_png(
    path: &Path,
    returns: &[(f64, f64)],
    training_success_pct: &[(f64, f64)],
    validation_success_pct: &[(f64, f64)],
    caption: &str,
) -> Result<(), FigureError> {
    let root = two_panels(path)?;
    let (left, right) = root.split_horizontally(600);
    let max_ep = returns.iter().map(|p| p.0).fold(1.0, f64::max);
    let finite: Vec<(f64, f64)> = returns.iter().copied().filter(|p| p.1.is_finite()).collect();
    let lo = finite.iter().map(|p| p.1).fold(0.0, f64::min);
    let hi = finite.iter().map(|p| p.1).fold(1.0, f64::max);
    let pad = 0.05 * (hi - lo);
    let mean: Vec<(f64, f64)> = (0..finite.len())
        .map(|i| {
            let w = &finite[i.saturating_sub(49)..=i];
            (finite[i].0, w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64)
        })
        .collect();
    let title = format!("(a) episode return - {caption}");
    let mut chart = episode_chart(&left, &title, max_ep, (lo - pad)..(hi + pad), "return")?;
    let light = RGBColor(170, 190, 230);
    chart
        .draw_series(finite.iter().map(|&p| Circle::new(p, 1, light.filled())))
        .map_err(draw_err)?;
    chart
        .draw_series(LineSeries::new(mean, RGBColor(30, 90, 200).stroke_width(2)))
        .map_err(draw_err)?
        .label("mean of the last 50")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], RGBColor(30, 90, 200)));
    legend(&mut chart, SeriesLabelPosition::LowerRight, 12)?;
    let title = format!("(b) success rate - {caption}");
    let mut chart = episode_chart(&right, &title, max_ep, 0.0..100.0, "success, %")?;
    let (train_c, val_c) = (RGBColor(30, 90, 200), RGBColor(200, 40, 40));
    chart
        .draw_series(LineSeries::new(training_success_pct.iter().copied(), train_c.stroke_width(2)))
        .map_err(draw_err)?
        .label("training episodes (epsilon-greedy, last 50)")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], train_c));
    chart
        .draw_series(LineSeries::new(validation_success_pct.iter().copied(), val_c.stroke_width(2)))
        .map_err(draw_err)?
        .label("greedy, validation learning maps")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], val_c));
    chart
        .draw_series(validation_success_pct.iter().map(|&p| Circle::new(p, 3, val_c.filled())))
        .map_err(draw_err)?;
    legend(&mut chart, SeriesLabelPosition::UpperLeft, 12)?;
    present(&root, path)?;
    Ok(())
}

/// The white 1200 x 460 canvas of a two-panel figure, font registered.
fn two_panels(path: &Path) -> Result<DrawingArea<BitMapBackend<'_>, Shift>, FigureError> {
    check_output(path)?;
    register_font()?;
    let root = BitMapBackend::new(path, (1200, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    Ok(root)
}

/// A panel of [`drl_curves_png`]: episodes on x (0..`max_ep`), `y` with its label.
fn episode_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    max_ep: f64,
    y: std::ops::Range<f64>,
    y_desc: &str,
) -> Result<MapChart<'a, DB>, FigureError> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_ep, y)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc(y_desc)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;
    Ok(chart)
}

/// One group of an evaluation as the bar figure shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalBar {
    /// Label under the bars (e.g. `30 obstacles`).
    pub label: String,
    /// Success, percent.
    pub success_pct: f64,
    /// Mean path cost of the successful missions, metres.
    pub path_cost_m: Option<f64>,
    /// The paper's success for the same obstacle count, percent.
    pub paper_success_pct: Option<f64>,
    /// The paper's path cost for the same obstacle count, metres.
    pub paper_path_cost_m: Option<f64>,
}

/// Bars of success and of path cost per group (measured: filled; the paper: outlined, when
/// known), side by side.
pub fn eval_bars_png(path: &Path, bars: &[EvalBar], caption: &str) -> Result<(), FigureError> {
    let root = two_panels(path)?;
    let (left, right) = root.split_horizontally(600);
    let n = bars.len().max(1);
    let measured = RGBColor(30, 90, 200);
    let paper = RGBColor(120, 120, 120);
    let costs: Vec<f64> =
        bars.iter().flat_map(|b| [b.path_cost_m, b.paper_path_cost_m]).flatten().collect();
    let cmin = costs.iter().copied().fold(f64::INFINITY, f64::min);
    let cmax = costs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (cmin, cmax) = if costs.is_empty() {
        (900.0, 1100.0)
    } else {
        ((cmin - 20.0).max(0.0), cmax + 20.0 + 0.3 * (cmax - cmin))
    };
    type Get = fn(&EvalBar) -> (Option<f64>, Option<f64>);
    let panels: [(&DrawingArea<_, Shift>, String, std::ops::Range<f64>, Get); 2] = [
        (&left, format!("success (%) - {caption}"), 0.0..125.0, |b| {
            (Some(b.success_pct), b.paper_success_pct)
        }),
        (&right, "mean path cost of successes (m)".to_string(), cmin..cmax, |b| {
            (b.path_cost_m, b.paper_path_cost_m)
        }),
    ];
    for (area, title, yr, get) in panels {
        let y0 = yr.start;
        let mut chart = ChartBuilder::on(area)
            .caption(title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n as f64, yr)
            .map_err(draw_err)?;
        let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 0.26 && i < labels.len() {
                    labels[i].clone()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 12))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(draw_err)?;
        for (i, b) in bars.iter().enumerate() {
            let (m, p) = get(b);
            let x = i as f64;
            if let Some(v) = m {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x + 0.15, y0), (x + 0.48, v)],
                        measured.filled(),
                    )))
                    .map_err(draw_err)?;
            }
            if let Some(v) = p {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x + 0.52, y0), (x + 0.85, v)],
                        paper.stroke_width(2),
                    )))
                    .map_err(draw_err)?;
            }
        }
        chart
            .draw_series(std::iter::once(Rectangle::new([(0.0, y0), (0.0, y0)], measured.filled())))
            .map_err(draw_err)?
            .label("measured")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], measured.filled()));
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, y0), (0.0, y0)],
                paper.stroke_width(2),
            )))
            .map_err(draw_err)?
            .label("paper (Table 1)")
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 14, y + 5)], paper.stroke_width(2))
            });
        legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
    }
    present(&root, path)?;
    Ok(())
}

/// One line of [`category_lines_png`]: a value per category (`None`: not measured there).
#[derive(Debug, Clone, PartialEq)]
pub struct CategorySeries {
    /// Legend label.
    pub label: String,
    /// One value per category.
    pub values: Vec<Option<f64>>,
}

/// Lines with markers over named categories (e.g. success per obstacle speed for several
/// policies), y from 0 to 105 % of the largest value (at least 100), legend middle left.
pub fn category_lines_png(
    path: &Path,
    categories: &[String],
    series: &[CategorySeries],
    caption: &str,
    x_desc: &str,
    y_desc: &str,
) -> Result<(), FigureError> {
    check_output(path)?;
    register_font()?;
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let n = categories.len().max(1);
    let ymax =
        series.iter().flat_map(|s| s.values.iter().flatten()).copied().fold(100.0f64, f64::max)
            * 1.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, (FONT, 18))
        .margin(14)
        .x_label_area_size(46)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..n as f64 - 0.5, 0.0..ymax)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < categories.len() {
                categories[i as usize].clone()
            } else {
                String::new()
            }
        })
        .x_desc(x_desc)
        .y_desc(y_desc)
        .y_label_formatter(&|v| format!("{v:.0}"))
        .label_style((FONT, 13))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;
    for (k, s) in series.iter().enumerate() {
        let color = Palette99::pick(k).to_rgba();
        let pts: Vec<(f64, f64)> =
            s.values.iter().enumerate().filter_map(|(i, v)| v.map(|v| (i as f64, v))).collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
            .map_err(draw_err)?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
            .map_err(draw_err)?;
    }
    legend(&mut chart, SeriesLabelPosition::MiddleLeft, 12)?;
    present(&root, path)?;
    Ok(())
}

/// One panel of [`tracks_grid_png`]: a map with one track.
#[derive(Debug, Clone)]
pub struct TrackPanel {
    /// The scenario the track ran in (drawn at time 0).
    pub scenario: uuv_sonar::scenario::Scenario,
    /// The track as `(x north, y east)` points.
    pub track: Vec<(f64, f64)>,
    /// Panel caption (scenario and outcome).
    pub caption: String,
    /// Time at which moving obstacles are drawn (e.g. the end of the mission), seconds.
    pub time_s: f64,
}

/// Up to `columns` maps per row, each with its track and the obstacles at the panel's time
/// (used for the failures of an evaluation and for the tracks of a scenario folder).
pub fn tracks_grid_png(
    path: &Path,
    panels: &[TrackPanel],
    columns: usize,
) -> Result<(), FigureError> {
    check_output(path)?;
    register_font()?;
    let columns = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(columns).max(1);
    let (pw, ph) = (420u32, 600u32);
    let root =
        BitMapBackend::new(path, (pw * columns as u32, ph * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let areas = root.split_evenly((rows, columns));
    for (p, area) in panels.iter().zip(areas.iter()) {
        let mut world = World::new(&p.scenario);
        world.set_time(p.time_s);
        let mut chart = map_chart(area, &p.scenario.map, &p.caption)?;
        draw_map(&mut chart, &world)?;
        draw_track(&mut chart, &p.track, TRACK_COLOR, "track")?;
    }
    present(&root, path)?;
    Ok(())
}

/// One series of [`soak_png`]: a process role's samples of one resource, `(time s, value)`.
#[derive(Debug, Clone, PartialEq)]
pub struct SoakSeries {
    /// Process role (`supervisor`, `sonar`, ...): the legend and the colour.
    pub role: String,
    /// Panel: 0 resident memory (MiB), 1 file descriptors, 2 threads, 3 `/dev/shm` files.
    pub panel: usize,
    /// The samples.
    pub points: Vec<(f64, f64)>,
}

/// The resources of a soak (`uuv-supervisor soak`) against wall time, one panel per resource
/// (resident memory, descriptors, threads, the runs' `/dev/shm` files), one colour per
/// process role; each sample is a dot (a restarted process starts a new run of dots).
pub fn soak_png(path: &Path, series: &[SoakSeries], caption: &str) -> Result<(), FigureError> {
    check_output(path)?;
    register_font()?;
    let root = BitMapBackend::new(path, (1400, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let (top, rest) = root.split_vertically(40);
    top.draw(&Text::new(caption.to_string(), (14, 10), (FONT, 20))).map_err(draw_err)?;
    let panels = rest.split_evenly((2, 2));
    let titles =
        ["resident memory (MiB)", "open file descriptors", "threads", "the runs' /dev/shm files"];
    let mut roles: Vec<&str> = series.iter().map(|s| s.role.as_str()).collect();
    roles.sort();
    roles.dedup();
    let t_max = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).fold(1.0f64, f64::max);
    for (k, area) in panels.iter().enumerate() {
        let mine: Vec<&SoakSeries> = series.iter().filter(|s| s.panel == k).collect();
        let y_max =
            mine.iter().flat_map(|s| s.points.iter().map(|p| p.1)).fold(1.0f64, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(titles[k], (FONT, 16))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, 0.0..y_max)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("wall time (s)")
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 13))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(draw_err)?;
        for s in mine {
            let i = roles.iter().position(|r| *r == s.role).unwrap_or(0);
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 1, color.filled())))
                .map_err(draw_err)?
                .label(s.role.clone())
                .legend(move |(x, y)| Circle::new((x + 8, y), 4, color.filled()));
        }
        if k != 3 {
            legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
        }
    }
    present(&root, path)?;
    Ok(())
}
