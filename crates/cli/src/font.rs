//! Text on pictures: labels of the contact sheets, rasterised with
//! `ab_glyph` from DejaVu Sans (bundled by the `dejavu` crate; Bitstream
//! Vera / DejaVu licence), anti-aliased, any Unicode the font covers.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use std::sync::OnceLock;

fn font() -> Option<&'static FontRef<'static>> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(dejavu::sans::regular()).ok())
        .as_ref()
}

/// The height of a line of text at `px` pixels (ascent + descent).
pub fn line_height(px: f32) -> usize {
    font().map_or(px.ceil() as usize, |f| {
        let s = f.as_scaled(PxScale::from(px));
        (s.ascent() - s.descent()).ceil() as usize
    })
}

/// Width in pixels of `text` at `px` pixels.
pub fn text_width(text: &str, px: f32) -> usize {
    let Some(f) = font() else { return 0 };
    let s = f.as_scaled(PxScale::from(px));
    let mut w = 0.0f32;
    let mut prev = None;
    for c in text.chars() {
        let id = s.glyph_id(c);
        if let Some(p) = prev {
            w += s.kern(p, id);
        }
        w += s.h_advance(id);
        prev = Some(id);
    }
    w.ceil() as usize
}

/// Draws `text` at `px` pixels into an RGB8 buffer of width `w` with the
/// line's top-left corner at `(x, y)`, blending `colour` by each pixel's
/// coverage; pixels outside the buffer are skipped.
pub fn draw(buf: &mut [u8], w: usize, x: usize, y: usize, text: &str, px: f32, colour: [u8; 3]) {
    let Some(f) = font() else { return };
    let h = buf.len() / (3 * w.max(1));
    let s = f.as_scaled(PxScale::from(px));
    let baseline = y as f32 + s.ascent();
    let mut caret = x as f32;
    let mut prev = None;
    for c in text.chars() {
        let id = s.glyph_id(c);
        if let Some(p) = prev {
            caret += s.kern(p, id);
        }
        let glyph = id.with_scale_and_position(s.scale(), point(caret, baseline));
        caret += s.h_advance(id);
        prev = Some(id);
        let Some(outline) = f.outline_glyph(glyph) else {
            continue;
        };
        let b = outline.px_bounds();
        outline.draw(|gx, gy, cov| {
            let (px_x, px_y) = (b.min.x as i64 + gx as i64, b.min.y as i64 + gy as i64);
            if px_x < 0 || px_y < 0 || px_x as usize >= w || px_y as usize >= h {
                return;
            }
            let o = (px_y as usize * w + px_x as usize) * 3;
            let a = cov.clamp(0.0, 1.0);
            for k in 0..3 {
                let v = buf[o + k] as f32 * (1.0 - a) + colour[k] as f32 * a;
                buf[o + k] = v.round() as u8;
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_font_loads_and_text_has_ink() {
        assert!(font().is_some(), "the bundled font must parse");
        let (w, h) = (80, 24);
        let mut buf = vec![255u8; w * h * 3];
        draw(&mut buf, w, 2, 2, "Hue 0–360", 16.0, [0, 0, 0]);
        let dark = buf.chunks(3).filter(|p| p[0] < 128).count();
        assert!(dark > 30, "{dark} dark pixels");
        assert!(text_width("Hue", 16.0) > 20 && text_width("Hue", 16.0) < 40);
        assert!(line_height(16.0) >= 16);
        // Mostly outside the buffer: clipped, no panic.
        draw(&mut buf, w, 70, 20, "WWW", 32.0, [1, 2, 3]);
        draw(&mut buf, w, 0, 0, "", 16.0, [1, 2, 3]);
    }
}
