//! The figures, as SVG and PNG: the success rates (one group of bars per (task,
//! setting[, demos]), a bar per method with its std over seeds as an error bar) and
//! loss curves (log scale, a line per series). Each comes from one drawing routine
//! over a three-primitive canvas (filled rectangles, lines, text), so the two files
//! always show the same figure.

use crate::summary::SummaryRow;
use crate::table::{METHOD_ORDER, method_title, task_position, task_title};

type Rgb = [u8; 3];

/// What a figure is drawn on.
trait Canvas {
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, color: Rgb);
    /// A 2 px line.
    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, color: Rgb);
    /// Text whose top edge is at `y`, centred on `x` when `centre`, else starting there;
    /// `scale` 1 is 8 px glyphs.
    fn text(&mut self, x: f64, y: f64, text: &str, scale: u32, centre: bool, color: Rgb);
}

/// Colour-blind-safe (Okabe–Ito, and a brown), by each method's place among those shown.
const PALETTE: [Rgb; 9] = [
    [0, 114, 178],
    [86, 180, 233],
    [140, 90, 50],
    [0, 158, 115],
    [213, 94, 0],
    [230, 159, 0],
    [204, 121, 167],
    [120, 120, 120],
    [240, 228, 66],
];
const SUBTITLE: &str = "bars: mean over seeds, whiskers: std";
const BLACK: Rgb = [0, 0, 0];
const GRID: Rgb = [220, 220, 220];
const BAR: f64 = 12.0;
const GAP: f64 = 18.0;
const LEFT: f64 = 56.0;
const TOP: f64 = 64.0;
const PLOT_H: f64 = 240.0;
const BOTTOM: f64 = 56.0;

/// The figure's size and content, computed once for both backends.
struct Figure {
    width: f64,
    height: f64,
    methods: Vec<String>,
    /// (task, setting, demos, one bar per method: (mean %, std %) where measured).
    groups: Vec<(String, String, usize, Vec<Option<(f64, f64)>>)>,
    show_demos: bool,
}

impl Figure {
    fn of(rows: &[SummaryRow]) -> Self {
        let pos = |v: &str, order: &[&str]| order.iter().position(|k| *k == v).unwrap_or(order.len());
        let mut methods: Vec<String> = rows.iter().map(|r| r.method.clone()).collect();
        methods.sort_by_key(|m| (pos(m, METHOD_ORDER), m.clone()));
        methods.dedup();
        let mut keys: Vec<(String, String, usize)> = rows
            .iter()
            .filter(|r| r.demos > 0 || rows.iter().all(|x| x.demos == 0))
            .map(|r| (r.task.clone(), r.setting.clone(), r.demos))
            .collect();
        keys.sort_by(|(t, s, d), (u, r, e)| {
            (task_position(t), t, s != "T", d).cmp(&(task_position(u), u, r != "T", e))
        });
        keys.dedup();
        let groups: Vec<_> = keys
            .into_iter()
            .map(|(t, s, d)| {
                let bars = methods
                    .iter()
                    .map(|m| {
                        rows.iter()
                            .find(|r| {
                                r.task == t
                                    && r.setting == s
                                    && r.method == *m
                                    && (r.demos == d || r.method == "expert")
                            })
                            .map(|r| (r.success_mean, r.success_std))
                    })
                    .collect();
                (t, s, d, bars)
            })
            .collect();
        let show_demos = groups.iter().any(|g| g.2 != groups[0].2);
        let group_w = methods.len() as f64 * BAR + GAP;
        let legend: f64 = methods.iter().map(|m| 30.0 + 8.0 * method_title(m).len() as f64).sum();
        let width = (LEFT + groups.len() as f64 * group_w + 24.0)
            .max(LEFT + legend.max(SUBTITLE.len() as f64 * 8.0 + 16.0 * 17.0) + 16.0);
        Self { width, height: TOP + PLOT_H + BOTTOM, methods, groups, show_demos }
    }

    fn draw_bars(&self, c: &mut dyn Canvas) {
        c.rect(0.0, 0.0, self.width, self.height, [255, 255, 255]);
        c.text(LEFT, 8.0, "Success rate (%)", 2, false, BLACK);
        c.text(LEFT + 16.0 * 17.0, 14.0, SUBTITLE, 1, false, BLACK);
        // Legend: one swatch per method.
        let mut x = LEFT;
        for (i, m) in self.methods.iter().enumerate() {
            let name = method_title(m);
            c.rect(x, 34.0, 10.0, 10.0, PALETTE[i % PALETTE.len()]);
            c.text(x + 14.0, 35.0, &name, 1, false, BLACK);
            x += 14.0 + 8.0 * name.len() as f64 + 16.0;
        }
        let y_of = |pct: f64| TOP + PLOT_H * (1.0 - pct.clamp(0.0, 100.0) / 100.0);
        let right = self.width - 16.0;
        for pct in [0.0, 25.0, 50.0, 75.0, 100.0] {
            c.rect(LEFT, y_of(pct), right - LEFT, 1.0, GRID);
            c.text(LEFT - 8.0 - 8.0 * 3.0, y_of(pct) - 4.0, &format!("{pct:>3.0}"), 1, false, BLACK);
        }
        c.rect(LEFT, TOP, 1.0, PLOT_H, BLACK);
        c.rect(LEFT, TOP + PLOT_H, right - LEFT, 1.0, BLACK);
        let group_w = self.methods.len() as f64 * BAR + GAP;
        let mut task_span: Option<(String, f64, f64)> = None;
        for (gi, (task, setting, demos, bars)) in self.groups.iter().enumerate() {
            let x0 = LEFT + GAP / 2.0 + gi as f64 * group_w;
            for (mi, bar) in bars.iter().enumerate() {
                let Some((mean, std)) = *bar else { continue };
                let x = x0 + mi as f64 * BAR;
                c.rect(x + 1.0, y_of(mean), BAR - 2.0, (TOP + PLOT_H) - y_of(mean), PALETTE[mi % PALETTE.len()]);
                if std > 0.0 {
                    let (lo, hi) = (y_of(mean - std), y_of(mean + std));
                    c.rect(x + BAR / 2.0 - 0.5, hi, 1.0, lo - hi, BLACK);
                    c.rect(x + 3.0, hi, BAR - 6.0, 1.0, BLACK);
                    c.rect(x + 3.0, lo, BAR - 6.0, 1.0, BLACK);
                }
            }
            let centre = x0 + (group_w - GAP) / 2.0;
            let label = if self.show_demos { format!("{setting} {demos}") } else { setting.clone() };
            c.text(centre, TOP + PLOT_H + 8.0, &label, 1, true, BLACK);
            // The task's name, centred under all of its groups.
            match &mut task_span {
                Some((t, _, end)) if t == task => *end = x0 + group_w - GAP,
                _ => {
                    if let Some((t, a, b)) = task_span.take() {
                        c.text((a + b) / 2.0, TOP + PLOT_H + 24.0, &task_title(&t), 1, true, BLACK);
                    }
                    task_span = Some((task.clone(), x0, x0 + group_w - GAP));
                }
            }
        }
        if let Some((t, a, b)) = task_span {
            c.text((a + b) / 2.0, TOP + PLOT_H + 24.0, &task_title(&t), 1, true, BLACK);
        }
    }
}

struct Svg(String);

impl Canvas for Svg {
    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, [r, g, b]: Rgb) {
        self.0 += &format!(
            "<line x1=\"{x0:.1}\" y1=\"{y0:.1}\" x2=\"{x1:.1}\" y2=\"{y1:.1}\" stroke=\"rgb({r},{g},{b})\" stroke-width=\"2\"/>\n"
        );
    }
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, [r, g, b]: Rgb) {
        self.0 += &format!(
            "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{w:.1}\" height=\"{h:.1}\" fill=\"rgb({r},{g},{b})\"/>\n"
        );
    }
    fn text(&mut self, x: f64, y: f64, text: &str, scale: u32, centre: bool, [r, g, b]: Rgb) {
        let size = 10 * scale;
        let anchor = if centre { "middle" } else { "start" };
        let escaped = text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;");
        self.0 += &format!(
            "<text x=\"{x:.1}\" y=\"{:.1}\" font-family=\"monospace\" font-size=\"{size}\" text-anchor=\"{anchor}\" fill=\"rgb({r},{g},{b})\">{escaped}</text>\n",
            y + 0.8 * size as f64
        );
    }
}

/// An RGB raster; text in the 8×8 public-domain font of `font8x8`.
struct Raster {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl Raster {
    fn put(&mut self, x: i64, y: i64, color: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.pixels[i..i + 3].copy_from_slice(&color);
        }
    }
}

impl Canvas for Raster {
    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, color: Rgb) {
        let steps = (2.0 * (x1 - x0).abs().max((y1 - y0).abs())).ceil().max(1.0) as usize;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let (x, y) = ((x0 + t * (x1 - x0)).round() as i64, (y0 + t * (y1 - y0)).round() as i64);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                self.put(x + dx, y + dy, color);
            }
        }
    }
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, color: Rgb) {
        if w <= 0.0 || h <= 0.0 {
            return;
        }
        let (x0, y0) = (x.round() as i64, y.round() as i64);
        let (x1, y1) = ((x + w).round().max(x0 as f64 + 1.0) as i64, (y + h).round().max(y0 as f64 + 1.0) as i64);
        for py in y0..y1 {
            for px in x0..x1 {
                self.put(px, py, color);
            }
        }
    }
    fn text(&mut self, x: f64, y: f64, text: &str, scale: u32, centre: bool, color: Rgb) {
        let s = scale as i64;
        let chars: Vec<char> = text.chars().collect();
        let width = chars.len() as i64 * 8 * s;
        let x0 = if centre { x.round() as i64 - width / 2 } else { x.round() as i64 };
        for (ci, ch) in chars.iter().enumerate() {
            let glyph = font8x8::legacy::BASIC_LEGACY.get(*ch as usize).copied().unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 1 {
                        for dy in 0..s {
                            for dx in 0..s {
                                let px = x0 + (ci as i64 * 8 + col) * s + dx;
                                self.put(px, y.round() as i64 + row as i64 * s + dy, color);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// What both backends render.
trait Drawing {
    fn size(&self) -> (f64, f64);
    fn draw(&self, c: &mut dyn Canvas);
}

impl Drawing for Figure {
    fn size(&self) -> (f64, f64) {
        (self.width, self.height)
    }
    fn draw(&self, c: &mut dyn Canvas) {
        self.draw_bars(c)
    }
}

fn render_svg(d: &dyn Drawing) -> String {
    let (w, h) = d.size();
    let mut c = Svg(format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" viewBox=\"0 0 {w:.0} {h:.0}\">\n"
    ));
    d.draw(&mut c);
    c.0 + "</svg>\n"
}

fn render_png(d: &dyn Drawing) -> Vec<u8> {
    let (w, h) = d.size();
    let (w, h) = (w.ceil() as usize, h.ceil() as usize);
    let mut c = Raster { width: w, height: h, pixels: vec![255; 3 * w * h] };
    d.draw(&mut c);
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().expect("PNG header into memory");
    writer.write_image_data(&c.pixels).expect("PNG data into memory");
    writer.finish().expect("PNG end into memory");
    bytes
}

/// The success figure as an SVG document.
pub fn svg(rows: &[SummaryRow]) -> String {
    render_svg(&Figure::of(rows))
}

/// The success figure as a PNG file's bytes.
pub fn png(rows: &[SummaryRow]) -> Vec<u8> {
    render_png(&Figure::of(rows))
}

/// Loss curves: a line per series over epochs 1, 2, …, on a log scale.
pub struct Curves<'a> {
    pub title: &'a str,
    pub names: &'a [String],
    /// `[epoch][series]`, positive.
    pub values: &'a [Vec<f64>],
}

const CURVE_W: f64 = 480.0;

impl Curves<'_> {
    /// Decades spanning the values: (lowest, highest) exponent.
    fn decades(&self) -> (i32, i32) {
        let finite: Vec<f64> = self.values.iter().flatten().copied().filter(|v| *v > 0.0 && v.is_finite()).collect();
        let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = finite.iter().copied().fold(0.0, f64::max);
        if finite.is_empty() {
            (-1, 0)
        } else {
            (lo.log10().floor() as i32, (hi.log10().ceil() as i32).max(lo.log10().floor() as i32 + 1))
        }
    }
}

impl Drawing for Curves<'_> {
    fn size(&self) -> (f64, f64) {
        (LEFT + CURVE_W + 24.0, TOP + PLOT_H + BOTTOM)
    }

    fn draw(&self, c: &mut dyn Canvas) {
        let (w, h) = self.size();
        c.rect(0.0, 0.0, w, h, [255, 255, 255]);
        c.text(LEFT, 8.0, self.title, 2, false, BLACK);
        let mut x = LEFT;
        for (i, name) in self.names.iter().enumerate() {
            c.rect(x, 34.0, 10.0, 10.0, PALETTE[i % PALETTE.len()]);
            c.text(x + 14.0, 35.0, name, 1, false, BLACK);
            x += 14.0 + 8.0 * name.len() as f64 + 16.0;
        }
        let (lo, hi) = self.decades();
        let y_of = |v: f64| {
            let t = (v.max(10f64.powi(lo)).log10() - lo as f64) / (hi - lo) as f64;
            TOP + PLOT_H * (1.0 - t.clamp(0.0, 1.0))
        };
        for e in lo..=hi {
            let y = y_of(10f64.powi(e));
            c.rect(LEFT, y, CURVE_W, 1.0, GRID);
            let label = format!("1e{e}");
            c.text(LEFT - 6.0 - 8.0 * label.len() as f64, y - 4.0, &label, 1, false, BLACK);
        }
        c.rect(LEFT, TOP, 1.0, PLOT_H, BLACK);
        c.rect(LEFT, TOP + PLOT_H, CURVE_W, 1.0, BLACK);
        let epochs = self.values.len().max(2);
        let x_of = |e: usize| LEFT + CURVE_W * e as f64 / (epochs - 1) as f64;
        for (s, _) in self.names.iter().enumerate() {
            for e in 1..self.values.len() {
                let (a, b) = (self.values[e - 1][s], self.values[e][s]);
                c.line(x_of(e - 1), y_of(a), x_of(e), y_of(b), PALETTE[s % PALETTE.len()]);
            }
        }
        c.text(LEFT, TOP + PLOT_H + 8.0, "1", 1, true, BLACK);
        c.text(LEFT + CURVE_W, TOP + PLOT_H + 8.0, &self.values.len().to_string(), 1, true, BLACK);
        c.text(LEFT + CURVE_W / 2.0, TOP + PLOT_H + 24.0, "epoch", 1, true, BLACK);
    }
}

impl Curves<'_> {
    pub fn svg(&self) -> String {
        render_svg(self)
    }

    pub fn png(&self) -> Vec<u8> {
        render_png(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::tests::cell;
    use crate::summary::summarise;

    fn rows() -> Vec<SummaryRow> {
        summarise(&[
            cell("open_door", "dp3", 25, 0, [20, 0], 20),
            cell("open_door", "etseed", 25, 0, [10, 10], 20),
            cell("open_door", "etseed", 25, 1, [14, 12], 20),
        ])
        .unwrap()
    }

    #[test]
    fn the_png_decodes_and_its_bars_have_the_measured_heights() {
        let bytes = png(&rows());
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let (w, h) = (info.width as usize, info.height as usize);
        let at = |x: usize, y: usize| [buf[3 * (y * w + x)], buf[3 * (y * w + x) + 1], buf[3 * (y * w + x) + 2]];
        // dp3's T bar (100%) is the first bar of the first group: count its coloured pixels in its middle column.
        let x = (LEFT + GAP / 2.0 + BAR / 2.0 - 2.0) as usize;
        let tall = (0..h).filter(|&y| at(x, y) == PALETTE[0]).count() as f64;
        assert!((tall - PLOT_H).abs() <= 2.0, "{tall} px for 100%");
        // dp3's NP bar (0%) is absent from the second group.
        let x_np = x + (2.0 * BAR + GAP) as usize;
        assert_eq!((0..h).filter(|&y| at(x_np, y) == PALETTE[0]).count(), 0);
        // etseed's T bar: 60%.
        let x_et = x + BAR as usize;
        let et = (0..h).filter(|&y| at(x_et, y) == PALETTE[1]).count() as f64;
        assert!((et - 0.6 * PLOT_H).abs() <= 2.0 + 1.0, "{et} px for 60%");
    }

    #[test]
    fn loss_curves_draw_one_line_per_series() {
        let names = vec!["falls".to_string(), "flat".to_string()];
        let values: Vec<Vec<f64>> = (0..5).map(|e| vec![10f64.powi(-e), 0.5]).collect();
        let c = Curves { title: "loss", names: &names, values: &values };
        assert_eq!(c.decades(), (-4, 0));
        let svg = c.svg();
        assert_eq!(svg.matches("<line").count(), 2 * 4, "4 segments per series");
        assert!(svg.contains(">falls<") && svg.contains(">1e-4<"));
        let decoder = png::Decoder::new(std::io::Cursor::new(c.png()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let w = info.width as usize;
        let coloured = |col: Rgb| buf.chunks(3).filter(|p| *p == col).count();
        // The flat series is a horizontal line across the plot (2 px thick), plus its swatch.
        assert!(coloured(PALETTE[1]) >= 2 * CURVE_W as usize, "{}", coloured(PALETTE[1]));
        assert!(coloured(PALETTE[0]) > 2 * PLOT_H as usize, "the falling series spans the height");
        assert!(w >= CURVE_W as usize);
    }

    #[test]
    fn the_svg_names_every_method_and_task() {
        let s = svg(&rows());
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        for word in ["DP3", "ET-SEED", "Open Door", ">T<", ">NP<"] {
            assert!(s.contains(word), "{word}");
        }
        assert_eq!(s.matches("<rect").count(), s.matches("/>").count());
    }
}
