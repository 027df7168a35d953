//! `sim-plot`: figures from recorded CSVs, each written as PNG and SVG.
//!
//! - `decay`: the paper's Figure 2 style: d and d_p against t, and a log panel with the fitted and
//!   the predicted rate.
//! - `sweep`: Figure 4(B) style: sup d (or d at a time) against c_p for a sweep of runs.
//! - `sphere`: Figure 1/3 style: agents and target on the sphere at chosen times, with their
//!   recent trails, in an orthographic view.

use anyhow::{bail, ensure, Context, Result};
use clap::{Parser, Subcommand};
use plotters::coord::Shift;
use plotters::prelude::*;
use sim_client::sim_protocol::outln;
use sim_core::fit_decay_rate;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-plot decay --metrics m.csv --window 40,150 --out decay       decay.png and decay.svg
  sim-plot sphere --states s.csv --times 0,50,200 --out sphere
  sim-plot sphere --mcap run.mcap --times 0,50,200 --out sphere    the frames of a recording"#;

/// sim-plot: turn recorded CSVs into PNG and SVG figures
///
/// The CSVs are those of `sim-server run --metrics/--states` or `sim-monitor --metrics/--states`.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    #[command(subcommand)]
    figure: Figure,
}

#[derive(Debug, Subcommand)]
enum Figure {
    /// d and d_p against t, with a log panel showing the fitted and the predicted rate.
    Decay {
        /// A metrics CSV (`sim-server run --metrics` or `sim-monitor --metrics`).
        #[arg(long)]
        metrics: PathBuf,
        /// The fit window `t0,t1`.
        #[arg(long, default_value = "40,150")]
        window: String,
        /// The theory's decay rate of d (μ/2), drawn as a reference slope along d.
        #[arg(long)]
        predicted: Option<f64>,
        /// The figure's title: the scenario and its parameters (default: the CSV's file name).
        #[arg(long)]
        title: Option<String>,
        /// Output path without extension (`.png` and `.svg` are written).
        #[arg(long)]
        out: PathBuf,
    },
    /// sup d over a window (or d at a time) against c_p, one metrics CSV per run.
    Sweep {
        /// Runs as `C_P=FILE.csv`, repeated.
        #[arg(long = "run", value_name = "C_P=FILE.csv", required = true)]
        runs: Vec<String>,
        /// The window `t0,t1` of the supremum.
        #[arg(long, default_value = "50,200")]
        window: String,
        /// Output path without extension.
        #[arg(long)]
        out: PathBuf,
    },
    /// Agents and target on the sphere at chosen times, with trails.
    Sphere {
        /// A states CSV.
        #[arg(long, required_unless_present = "mcap", conflicts_with = "mcap")]
        states: Option<PathBuf>,
        /// An MCAP recording instead (`sim-monitor --mcap`): its frames (`/agents`, `/scene`),
        /// the agents it shows.
        #[arg(long, value_name = "FILE.mcap")]
        mcap: Option<PathBuf>,
        /// The times of the panels, `t1,t2,...`.
        #[arg(long, default_value = "0,5,25,40,55,70,100,200")]
        times: String,
        /// The length of the trails in time.
        #[arg(long, default_value_t = 3.0)]
        trail: f64,
        /// Output path without extension.
        #[arg(long)]
        out: PathBuf,
    },
}

fn pair(s: &str, what: &str) -> Result<(f64, f64)> {
    let (a, b) = s.split_once(',').with_context(|| format!("{what}: expected t0,t1"))?;
    let (a, b): (f64, f64) = (a.trim().parse()?, b.trim().parse()?);
    ensure!(a < b, "{what}: t0 must be below t1");
    Ok((a, b))
}

/// Columns of a CSV by name, as f64 (rows that do not parse are an error naming the line).
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    fn read(path: &Path, numeric_from: usize) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines.next().context("empty CSV")?.split(',').map(str::to_string).collect();
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let row = line
                .split(',')
                .enumerate()
                .map(|(k, v)| if k < numeric_from { Ok(f64::NAN) } else { v.trim().parse::<f64>() })
                .collect::<Result<Vec<f64>, _>>()
                .with_context(|| format!("{} line {}: not a number", path.display(), i + 2))?;
            rows.push(row);
        }
        Ok(Table { header, rows })
    }

    fn col(&self, name: &str) -> Result<usize> {
        self.header.iter().position(|h| h == name).with_context(|| format!("no column `{name}`"))
    }
}

/// Draws `draw` once into a PNG and once into an SVG.
macro_rules! both {
    ($out:expr, $size:expr, $draw:ident, $($arg:expr),*) => {{
        let png = $out.with_extension("png");
        let svg = $out.with_extension("svg");
        {
            let root = BitMapBackend::new(&png, $size).into_drawing_area();
            $draw(&root, $($arg),*).map_err(|e| anyhow::anyhow!("drawing {}: {e}", png.display()))?;
            root.present().map_err(|e| anyhow::anyhow!("writing {}: {e:?}", png.display()))?;
        }
        {
            let root = SVGBackend::new(&svg, $size).into_drawing_area();
            $draw(&root, $($arg),*).map_err(|e| anyhow::anyhow!("drawing {}: {e}", svg.display()))?;
            root.present().map_err(|e| anyhow::anyhow!("writing {}: {e:?}", svg.display()))?;
        }
        outln!("wrote {} and {}", png.display(), svg.display())?;
    }};
}

type DrawResult = Result<(), String>;

fn e<E: std::fmt::Debug>(err: E) -> String {
    format!("{err:?}")
}

struct Decay {
    title: String,
    t: Vec<f64>,
    d: Vec<f64>,
    d_p: Vec<f64>,
    window: (f64, f64),
    fit: Option<(f64, f64)>,
    predicted: Option<f64>,
}

/// A tick label of t: no decimals where the ticks are whole numbers.
fn tick(t: &f64) -> String {
    if t.fract() == 0.0 {
        format!("{t:.0}")
    } else {
        format!("{t}")
    }
}

fn draw_decay<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &Decay) -> DrawResult {
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(&f.title, ("sans-serif", 24)).map_err(e)?;
    let panels = root.split_evenly((1, 3));
    let t_max = f.t.last().copied().unwrap_or(1.0);
    for (panel, (data, name, colour)) in
        panels.iter().zip([(&f.d, "d(t) = max |q_i - q_γ|", BLUE), (&f.d_p, "d_p(t) = max |p_i - p_γ|", RED)])
    {
        let y_max = data.iter().copied().fold(0.0, f64::max) * 1.05 + 1e-12;
        let mut chart = ChartBuilder::on(panel)
            .caption(name, ("sans-serif", 22))
            .margin(12)
            .margin_right(24)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, 0.0..y_max)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("t")
            .x_label_formatter(&tick)
            .y_desc(name.split(' ').next().unwrap_or(""))
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(f.t.iter().copied().zip(data.iter().copied()), colour.stroke_width(2)))
            .map_err(e)?;
    }
    let positive = |v: &[f64]| v.iter().copied().filter(|x| *x > 0.0).fold(f64::INFINITY, f64::min);
    let y_min = positive(&f.d).min(positive(&f.d_p)).max(1e-300);
    let y_max = f.d.iter().chain(&f.d_p).copied().fold(0.0, f64::max) * 2.0;
    let mut chart = ChartBuilder::on(&panels[2])
        .caption("d and d_p, log scale", ("sans-serif", 22))
        .margin(12)
        .margin_right(24)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, (y_min..y_max).log_scale())
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("t")
        .x_label_formatter(&tick)
        .y_desc("d, d_p")
        .y_label_formatter(&|y| format!("{y:.0e}"))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    let pos =
        |t: &[f64], v: &[f64]| t.iter().copied().zip(v.iter().copied()).filter(|(_, y)| *y > 0.0).collect::<Vec<_>>();
    chart
        .draw_series(LineSeries::new(pos(&f.t, &f.d), BLUE.stroke_width(2)))
        .map_err(e)?
        .label("d")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(pos(&f.t, &f.d_p), RED.stroke_width(2)))
        .map_err(e)?
        .label("d_p")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
    // The window as far as the run reached.
    let (t0, t1) = (f.window.0, f.window.1.min(t_max));
    if let Some((rate, intercept)) = f.fit {
        let line = [t0, t1].map(|t| (t, (intercept - rate * t).exp()));
        chart
            .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))
            .map_err(e)?
            .label(format!("fit on [{t0}, {t1}]: rate {rate:.4}"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        if let Some(pred) = f.predicted {
            // The theory's slope along d, through the fitted value at t0, dashed so that the
            // fit shows beneath it.
            let at_t0 = (intercept - rate * t0).exp();
            let line = [t0, t1].map(|t| (t, at_t0 * (-pred * (t - t0)).exp()));
            chart
                .draw_series(DashedLineSeries::new(line, 10, 6, GREEN.mix(0.9).stroke_width(2)))
                .map_err(e)?
                .label(format!("predicted rate μ/2 = {pred:.4}"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN.stroke_width(2)));
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(e)?;
    Ok(())
}

fn decay(metrics: &Path, window: &str, predicted: Option<f64>, title: Option<String>, out: &Path) -> Result<()> {
    let table = Table::read(metrics, 0)?;
    let (ct, cd, cdp) = (table.col("t")?, table.col("d")?, table.col("d_p")?);
    let column = |c: usize| table.rows.iter().map(|r| r[c]).collect::<Vec<f64>>();
    let (t, d, d_p) = (column(ct), column(cd), column(cdp));
    ensure!(t.len() >= 2, "{}: fewer than two rows", metrics.display());
    let window = pair(window, "--window")?;
    let fit = fit_decay_rate(t.iter().copied().zip(d.iter().copied()), window.0, window.1).map(|f| {
        // Recover the intercept of the least-squares line for drawing.
        let pts: Vec<(f64, f64)> = t
            .iter()
            .zip(&d)
            .filter(|(t, d)| **t >= window.0 && **t <= window.1 && **d > 0.0)
            .map(|(t, d)| (*t, d.ln()))
            .collect();
        let n = pts.len() as f64;
        let intercept = (pts.iter().map(|p| p.1).sum::<f64>() + f.rate * pts.iter().map(|p| p.0).sum::<f64>()) / n;
        (f.rate, intercept)
    });
    let title = title.unwrap_or_else(|| format!("{}", metrics.display()));
    let fig = Decay { title, t, d, d_p, window, fit, predicted };
    // The figures first, the lines after: a reader that closes stdout early gets both figures.
    both!(out, (1500, 480), draw_decay, &fig);
    if let Some((rate, _)) = fit {
        outln!("fitted decay rate {rate:.6} on t in [{}, {}]", window.0, window.1)?;
    }
    Ok(())
}

/// A tick label of a log axis: 1, 2 and 5 times a power of ten, without needless decimals; the
/// other key points (3, 4, 6, …) unlabelled, so that the labels never crowd.
fn log_tick(x: &f64) -> String {
    let mantissa = x / 10f64.powf(x.log10().floor());
    match [1.0, 2.0, 5.0, 10.0].iter().any(|m| (mantissa - m).abs() < 1e-6 * m) {
        true => format!("{}", (x * 1e9).round() / 1e9),
        false => String::new(),
    }
}

fn draw_sweep<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    points: &[(f64, f64)],
    window: (f64, f64),
) -> DrawResult {
    root.fill(&WHITE).map_err(e)?;
    let x_min = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min) / 1.5;
    let x_max = points.iter().map(|p| p.0).fold(0.0, f64::max) * 1.5;
    let bound = |c: f64| 2.0 / c.sqrt();
    let y_max = points.iter().map(|p| p.1).chain([bound(x_min)]).fold(0.0, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(root)
        .caption(format!("sup d on t in [{}, {}] against c_p", window.0, window.1), ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d((x_min..x_max).log_scale(), 0.0..y_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("c_p (log scale)")
        .x_label_formatter(&log_tick)
        .x_max_light_lines(0)
        .y_desc("sup d")
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(e)?;
    let curve: Vec<(f64, f64)> =
        (0..=100).map(|k| x_min * (x_max / x_min).powf(k as f64 / 100.0)).map(|c| (c, bound(c))).collect();
    chart
        .draw_series(LineSeries::new(curve, BLACK.mix(0.6).stroke_width(2)))
        .map_err(e)?
        .label("bound 2/√c_p")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(points.iter().copied(), BLUE.stroke_width(2)))
        .map_err(e)?
        .label("measured sup d")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart.draw_series(points.iter().map(|p| Circle::new(*p, 5, BLUE.filled()))).map_err(e)?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(e)?;
    Ok(())
}

fn sweep(runs: &[String], window: &str, out: &Path) -> Result<()> {
    let window = pair(window, "--window")?;
    let mut points = Vec::new();
    for run in runs {
        let (c, path) = run.split_once('=').with_context(|| format!("--run `{run}`: expected C_P=FILE.csv"))?;
        let c: f64 = c.trim().parse().with_context(|| format!("--run `{run}`: `{c}` is not a number"))?;
        ensure!(c > 0.0, "--run `{run}`: c_p must be > 0");
        let table = Table::read(Path::new(path), 0)?;
        let (ct, cd) = (table.col("t")?, table.col("d")?);
        let sup = table
            .rows
            .iter()
            .filter(|r| r[ct] >= window.0 && r[ct] <= window.1)
            .map(|r| r[cd])
            .fold(f64::NAN, f64::max);
        ensure!(sup.is_finite(), "{path}: no rows in the window");
        points.push((c, sup));
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    both!(out, (900, 600), draw_sweep, &points, window);
    for (c, sup) in &points {
        outln!("c_p {c}: sup d {sup:.6e} (bound {:.6e})", 2.0 / c.sqrt())?;
    }
    Ok(())
}

/// One body's recorded positions: (t, q).
type Track = Vec<(f64, [f64; 3])>;

struct SphereFig {
    times: Vec<f64>,
    trail: f64,
    target: Track,
    agents: Vec<Track>,
}

/// The viewing direction: azimuth and elevation in radians.
const VIEW: (f64, f64) = (0.6, 0.35);

/// Orthographic view from a fixed oblique direction; returns (x, y, depth).
fn view(q: &[f64; 3]) -> (f64, f64, f64) {
    let (az, el) = VIEW;
    let (x, y, z) = (q[0], q[1], q[2]);
    let x1 = x * az.cos() - y * az.sin();
    let y1 = x * az.sin() + y * az.cos();
    let depth = y1 * el.cos() + z * el.sin();
    let up = -y1 * el.sin() + z * el.cos();
    (x1, up, depth)
}

fn draw_sphere<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &SphereFig) -> DrawResult {
    root.fill(&WHITE).map_err(e)?;
    let (title, body) = root.split_vertically(30);
    let cols = 4.min(f.times.len()).max(1);
    let rows = f.times.len().div_ceil(cols);
    let panels = body.split_evenly((rows, cols));
    for (panel, &t) in panels.iter().zip(&f.times) {
        // A square plotting area in the middle of the panel, so that the sphere stays round.
        let panel = panel.titled(&format!("t = {t}"), ("sans-serif", 20)).map_err(e)?;
        let (w, h) = panel.dim_in_pixel();
        let side = w.min(h);
        let panel = panel.shrink(((w - side) / 2, (h - side) / 2), (side, side));
        let mut chart = ChartBuilder::on(&panel).margin(8).build_cartesian_2d(-1.15..1.15, -1.15..1.15).map_err(e)?;
        let circle: Vec<(f64, f64)> =
            (0..=120).map(|k| k as f64 / 120.0 * std::f64::consts::TAU).map(|a| (a.cos(), a.sin())).collect();
        chart.draw_series(LineSeries::new(circle, BLACK.mix(0.5))).map_err(e)?;
        let window = |track: &Track| -> Vec<(f64, f64, f64)> {
            track.iter().filter(|(s, _)| *s <= t + 1e-9 && *s >= t - f.trail - 1e-9).map(|(_, q)| view(q)).collect()
        };
        // The target first, the agents above it: once they have met it, they stay visible.
        let pts = window(&f.target);
        chart.draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), RGBColor(200, 160, 0))).map_err(e)?;
        if let Some(p) = pts.last() {
            chart.draw_series([Circle::new((p.0, p.1), 8, RGBColor(230, 190, 0).filled())]).map_err(e)?;
        }
        for track in &f.agents {
            let pts = window(track);
            chart.draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), BLUE.mix(0.6))).map_err(e)?;
            if let Some(p) = pts.last() {
                let colour = if p.2 >= 0.0 { RED.filled() } else { RED.mix(0.35).filled() };
                chart.draw_series([Circle::new((p.0, p.1), 4, colour)]).map_err(e)?;
            }
        }
    }
    let legend = ("sans-serif", 16).into_font();
    title
        .draw_text(
            &format!(
                "red: agents (faded: far side), blue: their trails over {} time units; yellow: target; seen from azimuth {} rad, elevation {} rad",
                f.trail, VIEW.0, VIEW.1
            ),
            &legend.color(&BLACK),
            (10, 8),
        )
        .map_err(e)?;
    Ok(())
}

/// The tracks of a states CSV: the target's and each agent's.
fn tracks_of_csv(states: &Path) -> Result<(Track, Vec<Track>)> {
    let table = Table::read(states, 3)?;
    ensure!(table.header.join(",") == sim_core::records::STATES_HEADER, "{}: not a states CSV", states.display());
    let text = std::fs::read_to_string(states)?;
    let mut target = Track::new();
    let mut agents: Vec<Track> = Vec::new();
    for (line, row) in text.lines().skip(1).filter(|l| !l.trim().is_empty()).zip(&table.rows) {
        let body = line.split(',').nth(2).unwrap_or("");
        let point = (line.split(',').nth(1).unwrap_or("0").parse::<f64>()?, [row[3], row[4], row[5]]);
        if body == "target" {
            target.push(point);
        } else {
            let i: usize = body.parse().with_context(|| format!("body `{body}`"))?;
            if agents.len() <= i {
                agents.resize(i + 1, Track::new());
            }
            agents[i].push(point);
        }
    }
    Ok((target, agents))
}

/// The tracks of an MCAP recording: the target's and each shown agent's, one point per frame.
#[cfg(feature = "foxglove")]
fn tracks_of_mcap(path: &Path) -> Result<(Track, Vec<Track>)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let frames = sim_tools::viewer::read::frames(&bytes).with_context(|| format!("{}", path.display()))?;
    if frames.windows(2).any(|w| w[1].epoch != w[0].epoch) {
        bail!("{}: the server was reset or restored during the recording; its epochs overlap in time", path.display());
    }
    let mut target = Track::new();
    let mut agents: Vec<Track> = Vec::new();
    for f in &frames {
        target.push((f.t, f.target));
        for a in &f.agents {
            let i = a.index as usize;
            if agents.len() <= i {
                agents.resize(i + 1, Track::new());
            }
            agents[i].push((f.t, a.q));
        }
    }
    // Agents the recording does not show (`--mcap-max-points`) have no track.
    agents.retain(|t| !t.is_empty());
    Ok((target, agents))
}

#[cfg(not(feature = "foxglove"))]
fn tracks_of_mcap(_path: &Path) -> Result<(Track, Vec<Track>)> {
    Err(sim_tools::viewer::ViewerError::NotBuilt("sim-plot").into())
}

fn sphere(states: Option<&Path>, mcap: Option<&Path>, times: &str, trail: f64, out: &Path) -> Result<()> {
    let (target, agents) = match (states, mcap) {
        (Some(states), _) => tracks_of_csv(states)?,
        (None, Some(mcap)) => tracks_of_mcap(mcap)?,
        (None, None) => bail!("give --states or --mcap"),
    };
    let times: Vec<f64> =
        times.split(',').map(|s| s.trim().parse::<f64>()).collect::<Result<_, _>>().context("--times")?;
    if times.is_empty() || target.is_empty() {
        bail!("nothing to draw: no times or no rows");
    }
    let (first, last) = (target[0].0, target[target.len() - 1].0);
    if let Some(t) = times.iter().find(|t| **t < first - 1e-9 || **t > last + 1e-9) {
        bail!("--times: t = {t} is outside the recorded run (t from {first} to {last}); pick times in that range");
    }
    let fig = SphereFig { times, trail, target, agents };
    let rows = fig.times.len().div_ceil(4) as u32;
    both!(out, (1400, 360 * rows + 30), draw_sphere, &fig);
    Ok(())
}

fn run() -> Result<ExitCode> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| anyhow::anyhow!("the embedded font does not load"))?;
    match Cli::parse().figure {
        Figure::Decay { metrics, window, predicted, title, out } => decay(&metrics, &window, predicted, title, &out)?,
        Figure::Sweep { runs, window, out } => sweep(&runs, &window, &out)?,
        Figure::Sphere { states, mcap, times, trail, out } => {
            sphere(states.as_deref(), mcap.as_deref(), &times, trail, &out)?
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    sim_tools::exit_with("sim-plot", run())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_axis_labels_one_two_and_five_times_a_power_of_ten_without_decimals() {
        let labels: Vec<String> = [0.5, 1.0, 2.0, 3.0, 9.0, 10.0, 20.0, 50.0, 100.0].iter().map(log_tick).collect();
        assert_eq!(labels, ["0.5", "1", "2", "", "", "10", "20", "50", "100"]);
    }
}
