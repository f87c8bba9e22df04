//! Compositing the bricks' partial base planes: direct-send by strips of rows.
//!
//! Each rank owns a strip of the base plane's rows. Every rank sends each strip owner the part
//! of its partial base plane that lies in that strip and in the rectangle its brick drew
//! (nothing when they miss); the owner composites the parts it receives front to back in the
//! bricks' visibility order with `over`, and the strips are gathered to rank 0 for the warp.
//! Direct-send rather than binary-swap: it takes one exchange for any rank count (binary-swap
//! needs a power of two or extra folding rounds), each rank sends only its brick's rectangle,
//! and at the rank counts of one node or a few it sends no more than binary-swap would.
//!
//! A transparent pixel (all four channels zero) changes nothing under `over` (`0 + 1 x b` and
//! `f + (1 - a) x 0` are exact), so leaving the zeros outside a rectangle out changes no bit.

/// A half-open rectangle of base-plane pixels: columns `x0 .. x1`, rows `y0 .. y1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Rect {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Rect {
    /// Pixels in the rectangle.
    pub fn pixels(&self) -> usize {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }

    /// The rows `y0 .. y1` of this rectangle (empty when they miss).
    pub fn rows(&self, y0: usize, y1: usize) -> Rect {
        let (a, b) = (self.y0.max(y0), self.y1.min(y1));
        if a >= b {
            return Rect::default();
        }
        Rect {
            y0: a,
            y1: b,
            ..*self
        }
    }

    /// As four integers (for the exchange of every rank's rectangle).
    pub fn to_array(self) -> [u64; 4] {
        [self.x0, self.y0, self.x1, self.y1].map(|v| v as u64)
    }

    pub fn from_array(v: [u64; 4]) -> Rect {
        let [x0, y0, x1, y1] = v.map(|v| v as usize);
        Rect { x0, y0, x1, y1 }
    }
}

/// The smallest rectangle holding every pixel of `pixels` (`width` a row) that is not
/// transparent black; empty when there is none.
pub fn drawn_rect(pixels: &[[f32; 4]], width: usize) -> Rect {
    let mut r = Rect {
        x0: usize::MAX,
        y0: usize::MAX,
        x1: 0,
        y1: 0,
    };
    for (y, row) in pixels.chunks(width.max(1)).enumerate() {
        let drawn = |p: &[f32; 4]| *p != [0.0; 4];
        if let Some(first) = row.iter().position(drawn) {
            let last = row.iter().rposition(drawn).unwrap_or(first);
            r.x0 = r.x0.min(first);
            r.x1 = r.x1.max(last + 1);
            r.y0 = r.y0.min(y);
            r.y1 = y + 1;
        }
    }
    if r.x1 == 0 {
        Rect::default()
    } else {
        r
    }
}

/// The rows `[y0, y1)` of strip `r` of `n` over `height` rows: as even as can be.
pub fn strip(height: usize, n: usize, r: usize) -> (usize, usize) {
    (height * r / n, height * (r + 1) / n)
}

/// The pixels of `rect` of a plane `width` wide, row after row, as `f32`s.
pub fn cut(pixels: &[[f32; 4]], width: usize, rect: Rect, out: &mut Vec<f32>) {
    for y in rect.y0..rect.y1 {
        for p in &pixels[y * width + rect.x0..y * width + rect.x1] {
            out.extend_from_slice(p);
        }
    }
}

/// `acc = acc over part`: the part, the pixels of `rect` row after row, lies behind what
/// `acc` (the strip from row `strip_y0`, `width` a row) holds so far.
pub fn over_behind(acc: &mut [[f32; 4]], width: usize, strip_y0: usize, rect: Rect, part: &[f32]) {
    let mut src = part.chunks_exact(4);
    for y in rect.y0..rect.y1 {
        let row = (y - strip_y0) * width;
        for f in &mut acc[row + rect.x0..row + rect.x1] {
            let b = src.next().expect("the part holds its rectangle");
            let t = 1.0 - f[3];
            for c in 0..4 {
                f[c] += t * b[c];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_drawn_rectangle_holds_every_coloured_pixel_and_no_more() {
        let w = 7;
        let mut px = vec![[0.0f32; 4]; w * 5];
        assert_eq!(drawn_rect(&px, w), Rect::default());
        px[w + 2] = [0.0, 0.0, 0.0, 0.5];
        px[3 * w + 5] = [0.1, 0.0, 0.0, 0.0];
        assert_eq!(
            drawn_rect(&px, w),
            Rect {
                x0: 2,
                y0: 1,
                x1: 6,
                y1: 4
            }
        );
    }

    #[test]
    fn strips_cover_every_row_once() {
        for h in [1, 7, 512] {
            for n in 1..=9 {
                let mut next = 0;
                for r in 0..n {
                    let (a, b) = strip(h, n, r);
                    assert_eq!(a, next);
                    next = b;
                }
                assert_eq!(next, h);
            }
        }
    }

    #[test]
    fn over_puts_the_part_behind_what_is_there() {
        let w = 3;
        let mut acc = vec![[0.0f32; 4]; w * 2];
        acc[4] = [0.5, 0.0, 0.0, 0.5];
        let rect = Rect {
            x0: 1,
            y0: 1,
            x1: 3,
            y1: 2,
        };
        // Strip from row 0; the part covers pixels (1, 1) and (2, 1).
        over_behind(
            &mut acc,
            w,
            0,
            rect,
            &[0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0],
        );
        assert_eq!(acc[4], [0.5, 0.5, 0.0, 1.0]);
        assert_eq!(acc[5], [0.0, 0.0, 1.0, 1.0]);
        let mut cut_out = Vec::new();
        cut(&acc, w, rect, &mut cut_out);
        assert_eq!(cut_out.len(), 8);
    }
}
