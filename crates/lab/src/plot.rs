//! Labelled scatter plots on log-log axes, drawn by plotters' `ChartBuilder`.
//!
//! Text is drawn by plotters' `ab_glyph` feature from DejaVu Sans, embedded in the binary from
//! `assets/fonts/` (its licence beside it), so that a plot looks the same on every machine and
//! needs no system font. The SVG keeps its text as `<text>` elements; the PNG rasterises it.

use std::sync::OnceLock;

use plotters::coord::combinators::BindKeyPoints;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use sampar_core::{Error, Result};

/// The family name the embedded font is registered under.
const FONT: &str = "sans-serif";
/// DejaVu Sans (Bitstream Vera licence, `assets/fonts/DejaVuSans-LICENSE.txt`).
static FONT_BYTES: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// Plot size in pixels.
pub const PLOT_SIZE: (u32, u32) = (1040, 600);
/// Width of the legend column on the right.
const LEGEND_WIDTH: u32 = 300;

/// One family of points: a colour, a legend entry, whether its points are joined in order of
/// `x`, and whether its marker is a ring rather than a disc (so that it shows around a
/// coincident disc of another series).
pub(crate) struct Series {
    pub name: String,
    pub colour: RGBColor,
    pub joined: bool,
    pub hollow: bool,
}

impl Series {
    /// The marker of this series at `at`.
    fn marker<C>(&self, at: C) -> Circle<C, i32> {
        if self.hollow {
            Circle::new(at, 7, self.colour.stroke_width(2))
        } else {
            Circle::new(at, 5, self.colour.filled())
        }
    }
}

/// One point of a series, with its label and whether it is ringed (the Pareto front).
pub(crate) struct Point {
    pub x: f64,
    pub y: f64,
    pub series: usize,
    pub label: String,
    pub ringed: bool,
}

/// Everything a plot shows.
pub(crate) struct ScatterPlot {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub series: Vec<Series>,
    pub points: Vec<Point>,
    /// The legend entry of the ringed points, joined by a black line.
    pub ring_name: String,
    /// Grey lines under the legend.
    pub notes: Vec<String>,
}

/// Registers the embedded font once per process.
fn font_ready() -> Result<()> {
    static READY: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    READY
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| "the embedded font (assets/fonts/DejaVuSans.ttf) is not a TTF".into())
        })
        .clone()
        .map_err(Error::InvalidSetting)
}

/// A log-10 range covering the positive finite `values`, padded by a tenth of a decade, at
/// least half a decade wide.
fn log_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(f64::log10)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 0.0);
    }
    if hi - lo < 0.5 {
        let mid = 0.5 * (lo + hi);
        (lo, hi) = (mid - 0.25, mid + 0.25);
    }
    let pad = 0.1 * (hi - lo);
    10f64.powf(lo - pad)..10f64.powf(hi + pad)
}

/// Tick values of a log axis over `range`: decades, or 1-2-5 steps when it spans under two
/// decades (1-2-3-5 under one).
fn log_ticks(range: &std::ops::Range<f64>) -> Vec<f64> {
    let (lo, hi) = (range.start.log10(), range.end.log10());
    let mantissas: &[f64] = if hi - lo < 1.0 {
        &[1.0, 2.0, 3.0, 5.0]
    } else if hi - lo < 2.0 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    let mut out = Vec::new();
    for e in (lo.floor() as i32)..=(hi.ceil() as i32) {
        for m in mantissas {
            let v = m * 10f64.powi(e);
            if (lo..=hi).contains(&v.log10()) {
                out.push(v);
            }
        }
    }
    out
}

/// A tick value as short text: `0.05`, `2`, `1e-5`.
fn tick_text(v: f64) -> String {
    if v.is_nan() || v <= 0.0 {
        return String::new();
    }
    if (1e-4..1e4).contains(&v) {
        let decimals = (-v.log10().floor()).max(0.0) as usize;
        format!("{v:.decimals$}")
    } else {
        let e = v.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        if (m - 1.0).abs() < 1e-9 {
            format!("1e{e}")
        } else {
            format!("{m:.0}e{e}")
        }
    }
}

/// A pixel rectangle, `x0 <= x < x1`, `y0 <= y < y1`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rect {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl Rect {
    fn at((x, y): (i32, i32), (w, h): (u32, u32)) -> Rect {
        Rect {
            x0: x,
            y0: y,
            x1: x + w as i32,
            y1: y + h as i32,
        }
    }

    fn overlaps(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }

    fn inside(&self, o: &Rect) -> bool {
        self.x0 >= o.x0 && self.x1 <= o.x1 && self.y0 >= o.y0 && self.y1 <= o.y1
    }
}

/// The top-left corner for a label of `size` beside the point at pixel `p`: the first place
/// around it (right above, right below, left above, left below, level, then further up and
/// down) that stays in `bounds` and covers nothing `taken`; right above when none is free.
fn place_label((px, py): (i32, i32), size: (u32, u32), taken: &[Rect], bounds: Rect) -> (i32, i32) {
    let (w, h) = (size.0 as i32, size.1 as i32);
    let (right, left) = (px + 9, px - 9 - w);
    let (above, below) = (py - 6 - h, py + 6);
    let mut candidates = vec![
        (right, above),
        (right, below),
        (left, above),
        (left, below),
        (right, py - h / 2),
        (left, py - h / 2),
    ];
    for k in 1..=4 {
        for x in [right, left] {
            candidates.push((x, above - k * h));
            candidates.push((x, below + k * h));
        }
    }
    candidates
        .iter()
        .copied()
        .find(|&c| {
            let r = Rect::at(c, size);
            r.inside(&bounds) && !taken.iter().any(|t| t.overlaps(&r))
        })
        .unwrap_or(candidates[0])
}

fn draw_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> Error {
    Error::InvalidSetting(format!("cannot draw the plot: {e}"))
}

/// Draws `plot` onto `area` ([`PLOT_SIZE`]): the chart with its log axes on the left, the
/// legend and notes on the right.
fn draw<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, plot: &ScatterPlot) -> Result<()>
where
    DB::ErrorType: 'static,
{
    font_ready()?;
    let ink = RGBColor(30, 30, 30);
    area.fill(&WHITE).map_err(draw_error)?;
    let (chart_area, legend_area) = area.split_horizontally(PLOT_SIZE.0 - LEGEND_WIDTH);
    let xs = log_range(plot.points.iter().map(|p| p.x));
    let ys = log_range(plot.points.iter().map(|p| p.y));
    let mut chart = ChartBuilder::on(&chart_area)
        .caption(&plot.title, (FONT, 18).into_font().color(&ink))
        .margin(14)
        .x_label_area_size(52)
        .y_label_area_size(78)
        .build_cartesian_2d(
            xs.clone().log_scale().with_key_points(log_ticks(&xs)),
            ys.clone().log_scale().with_key_points(log_ticks(&ys)),
        )
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(plot.x_desc.as_str())
        .y_desc(plot.y_desc.as_str())
        .label_style((FONT, 13).into_font().color(&ink))
        .axis_desc_style((FONT, 15).into_font().color(&ink))
        .x_label_formatter(&|v| tick_text(*v))
        .y_label_formatter(&|v| tick_text(*v))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()
        .map_err(draw_error)?;
    // Joined series, in order of x.
    let in_order = |keep: &dyn Fn(&Point) -> bool| {
        let mut v: Vec<(f64, f64)> = plot
            .points
            .iter()
            .filter(|p| keep(p))
            .map(|p| (p.x, p.y))
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        v
    };
    for (i, s) in plot.series.iter().enumerate().filter(|(_, s)| s.joined) {
        let line = in_order(&|p| p.series == i);
        chart
            .draw_series(LineSeries::new(line, s.colour.stroke_width(2)))
            .map_err(draw_error)?;
    }
    // The ringed points (the Pareto front), joined by a black line.
    let front = in_order(&|p| p.ringed);
    chart
        .draw_series(LineSeries::new(front.clone(), BLACK.stroke_width(2)))
        .map_err(draw_error)?;
    chart
        .draw_series(
            front
                .iter()
                .map(|&c| Circle::new(c, 9, BLACK.stroke_width(2))),
        )
        .map_err(draw_error)?;
    // The points.
    chart
        .draw_series(
            plot.points
                .iter()
                .map(|p| plot.series[p.series].marker((p.x, p.y))),
        )
        .map_err(draw_error)?;
    // Their labels, where they cover no other label or point; one label for coincident
    // points of the same name.
    let (px, py) = chart.plotting_area().get_pixel_range();
    let bounds = Rect {
        x0: px.start,
        y0: py.start,
        x1: px.end,
        y1: py.end,
    };
    let pixel = |p: &Point| chart.backend_coord(&(p.x, p.y));
    let mut taken: Vec<Rect> = plot
        .points
        .iter()
        .map(|p| {
            let (x, y) = pixel(p);
            Rect::at((x - 6, y - 6), (13, 13))
        })
        .collect();
    let mut placed: Vec<(&str, (i32, i32))> = Vec::new();
    for p in &plot.points {
        let at = pixel(p);
        if p.label.is_empty()
            || placed
                .iter()
                .any(|(t, q)| *t == p.label && (q.0 - at.0).abs() <= 12 && (q.1 - at.1).abs() <= 12)
        {
            continue;
        }
        let style = (FONT, 13).into_font().color(&plot.series[p.series].colour);
        let size = area
            .estimate_text_size(&p.label, &style)
            .map_err(draw_error)?;
        let corner = place_label(at, size, &taken, bounds);
        taken.push(Rect::at(corner, size));
        placed.push((&p.label, at));
        area.draw(&Text::new(p.label.clone(), corner, style))
            .map_err(draw_error)?;
    }
    // The legend: a marker and a name per series that has points, the ring, the notes.
    let left = |y: i32| (28, y);
    let entry = (FONT, 15)
        .into_font()
        .color(&ink)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let mut y = 40;
    for (i, s) in plot.series.iter().enumerate() {
        if !plot.points.iter().any(|p| p.series == i) {
            continue;
        }
        legend_area.draw(&s.marker((10, y))).map_err(draw_error)?;
        legend_area
            .draw(&Text::new(s.name.clone(), left(y), entry.clone()))
            .map_err(draw_error)?;
        y += 26;
    }
    legend_area
        .draw(&Circle::new((10, y), 9, BLACK.stroke_width(2)))
        .map_err(draw_error)?;
    legend_area
        .draw(&Text::new(plot.ring_name.clone(), left(y), entry.clone()))
        .map_err(draw_error)?;
    y += 34;
    let note = (FONT, 14)
        .into_font()
        .color(&RGBColor(90, 90, 90))
        .pos(Pos::new(HPos::Left, VPos::Center));
    for n in &plot.notes {
        legend_area
            .draw(&Text::new(n.clone(), (0, y), note.clone()))
            .map_err(draw_error)?;
        y += 22;
    }
    area.present().map_err(draw_error)
}

/// The plot as SVG text (its text as `<text>` elements in the font family `sans-serif`).
pub(crate) fn svg(plot: &ScatterPlot) -> Result<String> {
    let mut s = String::new();
    {
        let area = SVGBackend::with_string(&mut s, PLOT_SIZE).into_drawing_area();
        draw(&area, plot)?;
    }
    Ok(s)
}

/// The plot as 8-bit RGB pixels, row-major, [`PLOT_SIZE`].
pub(crate) fn rgb(plot: &ScatterPlot) -> Result<Vec<u8>> {
    let (w, h) = PLOT_SIZE;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let area = BitMapBackend::with_buffer(&mut buf, PLOT_SIZE).into_drawing_area();
        draw(&area, plot)?;
    }
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_text_is_short() {
        assert_eq!(tick_text(0.05), "0.05");
        assert_eq!(tick_text(2.0), "2");
        assert_eq!(tick_text(1e-5), "1e-5");
        assert_eq!(tick_text(3e-6), "3e-6");
    }

    #[test]
    fn log_ticks_are_decades_or_finer_steps() {
        assert_eq!(log_ticks(&(0.001..10.0)), [0.001, 0.01, 0.1, 1.0, 10.0]);
        assert_eq!(log_ticks(&(0.0015..0.0045)), [0.002, 0.003]);
        assert!(log_ticks(&(0.01..0.5)).contains(&0.05));
    }

    #[test]
    fn log_ranges_cover_their_values_with_room() {
        let r = log_range([0.01, 1.0].into_iter());
        assert!(r.start < 0.01 && r.end > 1.0);
        // One value, and none: at least half a decade.
        let r = log_range([0.2].into_iter());
        assert!(r.end / r.start >= 10f64.powf(0.5));
        let r = log_range([f64::NAN, 0.0, -1.0].into_iter());
        assert!(r.start > 0.0 && r.end > r.start);
    }

    #[test]
    fn labels_avoid_what_is_taken_and_stay_inside() {
        let bounds = Rect {
            x0: 0,
            y0: 0,
            x1: 200,
            y1: 200,
        };
        let size = (40, 12);
        let first = place_label((100, 100), size, &[], bounds);
        let taken = [Rect::at(first, size)];
        let second = place_label((100, 100), size, &taken, bounds);
        assert!(!Rect::at(second, size).overlaps(&taken[0]));
        assert!(Rect::at(second, size).inside(&bounds));
        // At the right edge the label goes left.
        let edge = place_label((195, 100), size, &[], bounds);
        assert!(edge.0 < 195);
    }
}
