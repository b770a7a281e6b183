//! 8- and 16-bit PNGs streamed row by row into a stack's samples.
//!
//! A stack's PNGs are decoded by the png crate (the image crate's own PNG
//! decoder), but row by row into the stack instead of into a whole decoded
//! image that is then copied: no image-sized buffer is allocated, zeroed and
//! byte-swapped per file, only the pixels the stack keeps are converted, and
//! when a mask is known before decoding the rows below its last pixel are
//! not decompressed at all (on DiLiGenT's ball, a third of every file). The
//! chunks left unread are still checked: every chunk's CRC is verified and
//! the file must end with `IEND`, so a truncated file, or one damaged after
//! it was written (a CRC no longer matches), is refused as a full decode
//! refuses it. What this cannot see is compressed data that is malformed
//! below the mask under valid CRCs (an encoder's bug, not damage in
//! storage): that part is never decompressed, so it is not noticed, and the
//! pixels used are unaffected.
//!
//! Anything this path does not handle (interlaced, palette or sub-byte
//! files, a sample type other than the file's, a file that fails here for
//! any reason) returns `None`, and the caller decodes the file the general
//! way, which also words the error of a damaged file.

use crate::photometric::Sample;
use std::any::TypeId;
use std::io::Cursor;

/// The eight bytes every PNG file starts with.
const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Decodes the PNG `bytes` of `size` (width, height) into `dst`, an image's
/// share of a stack with `cd` channels (a grey file replicated into a
/// colour stack, alpha dropped), all pixels or, with `keep` (sorted
/// `row * width + column` indices), only those. Returns the file's channel
/// count (1 or 3), or `None` when this path does not handle the file.
pub(crate) fn stream_into<D: Sample>(
    bytes: &[u8],
    size: (usize, usize),
    cd: usize,
    dst: &mut [D],
    keep: Option<&[usize]>,
) -> Option<usize> {
    if !bytes.starts_with(&SIGNATURE) {
        return None;
    }
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().ok()?;
    let info = reader.info();
    let (w, h) = size;
    if info.interlaced || (info.width as usize, info.height as usize) != size {
        return None;
    }
    let spp = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return None,
    };
    let cs = if spp >= 3 { 3 } else { 1 };
    let bits = match info.bit_depth {
        png::BitDepth::Eight => 8,
        png::BitDepth::Sixteen => 16,
        _ => return None,
    };
    if cs > cd || dst.len() != keep.map_or(w * h, <[usize]>::len) * cd {
        return None;
    }
    // The rows the stack needs: up to the mask's last pixel.
    let rows = match keep {
        Some(k) => k.last().map_or(0, |&i| i / w + 1),
        None => h,
    };
    if keep.is_some_and(|k| k.last().is_some_and(|&i| i >= w * h)) {
        return None;
    }
    let shape = Shape {
        w,
        cd,
        spp,
        cs,
        rows,
    };
    let done = if TypeId::of::<D>() == TypeId::of::<u8>() && bits == 8 {
        let d: &mut [u8] = bytemuck::cast_slice_mut(dst);
        rows_into::<u8, 1>(&mut reader, d, &shape, keep, |b| b[0])
    } else if TypeId::of::<D>() == TypeId::of::<u16>() {
        let d: &mut [u16] = bytemuck::cast_slice_mut(dst);
        if bits == 16 {
            rows_into::<u16, 2>(&mut reader, d, &shape, keep, |b| {
                u16::from_be_bytes([b[0], b[1]])
            })
        } else {
            // An 8-bit file in a 16-bit stack: widened exactly (`v * 257`).
            rows_into::<u16, 1>(&mut reader, d, &shape, keep, |b| u16::from(b[0]) * 257)
        }
    } else {
        None
    };
    done?;
    if rows < h {
        // The rest is not decompressed; its chunks are still checked.
        drop(reader);
        chunks_intact(bytes).then_some(cs)
    } else {
        reader.finish().ok()?;
        Some(cs)
    }
}

/// The layout of one file's rows and of its share of the stack.
struct Shape {
    w: usize,
    cd: usize,
    /// Samples per pixel in the file (alpha included).
    spp: usize,
    /// Colour channels in the file (1 or 3).
    cs: usize,
    /// Rows to decode.
    rows: usize,
}

/// Reads `shape.rows` rows of `B`-byte samples, converting each kept one
/// with `conv`.
fn rows_into<T: Copy, const B: usize>(
    reader: &mut png::Reader<Cursor<&[u8]>>,
    dst: &mut [T],
    shape: &Shape,
    keep: Option<&[usize]>,
    conv: impl Fn(&[u8]) -> T,
) -> Option<()> {
    let &Shape {
        w,
        cd,
        spp,
        cs,
        rows,
    } = shape;
    let px = spp * B;
    // The pixels `src` of a row into `out` (`cd` samples each): every
    // sample in order when the file's are the stack's, else the colour
    // channels (a grey one replicated), alpha dropped.
    let convert = |src: &[u8], out: &mut [T]| {
        if spp == cd {
            for (d, b) in out.iter_mut().zip(src.chunks_exact(B)) {
                *d = conv(b);
            }
        } else {
            for (o, p) in out.chunks_exact_mut(cd).zip(src.chunks_exact(px)) {
                for (ch, d) in o.iter_mut().enumerate() {
                    let s = if cs == 1 { 0 } else { ch * B };
                    *d = conv(&p[s..s + B]);
                }
            }
        }
    };
    let mut j = 0;
    for r in 0..rows {
        let row = reader.next_row().ok()??;
        let data = row.data();
        if data.len() != w * px {
            return None;
        }
        match keep {
            None => convert(data, &mut dst[r * w * cd..(r + 1) * w * cd]),
            Some(keep) => {
                let (base, end) = (r * w, (r + 1) * w);
                while j < keep.len() && keep[j] < end {
                    // A run of consecutive kept pixels of this row.
                    let c0 = keep[j] - base;
                    let mut len = 1;
                    while j + len < keep.len()
                        && keep[j + len] == keep[j] + len
                        && keep[j] + len < end
                    {
                        len += 1;
                    }
                    convert(
                        &data[c0 * px..(c0 + len) * px],
                        &mut dst[j * cd..(j + len) * cd],
                    );
                    j += len;
                }
            }
        }
    }
    Some(())
}

/// Whether `bytes` (a PNG file) is a run of whole chunks with matching
/// CRCs, ending with `IEND`.
fn chunks_intact(bytes: &[u8]) -> bool {
    let mut p = SIGNATURE.len();
    loop {
        let Some(head) = bytes.get(p..p + 8) else {
            return false;
        };
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        if len > i32::MAX as usize {
            return false;
        }
        let Some(body) = bytes.get(p + 4..p + 8 + len) else {
            return false;
        };
        let Some(crc) = bytes.get(p + 8 + len..p + 12 + len) else {
            return false;
        };
        if crc32fast::hash(body).to_be_bytes() != crc {
            return false;
        }
        if &body[..4] == b"IEND" {
            return true;
        }
        p += 12 + len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::dataset::put;
    use crate::io::image::{ReadOptions, decode_native};
    use std::path::Path;

    /// A PNG of `w x h` with `spp` samples per pixel at `bits`, its samples
    /// a pattern every filter type changes, written with `filter`.
    fn encode(w: u32, h: u32, spp: usize, bits: u8, filter: png::Filter) -> Vec<u8> {
        let mut out = Vec::new();
        let mut e = png::Encoder::new(&mut out, w, h);
        e.set_color(match spp {
            1 => png::ColorType::Grayscale,
            2 => png::ColorType::GrayscaleAlpha,
            3 => png::ColorType::Rgb,
            _ => png::ColorType::Rgba,
        });
        e.set_depth(if bits == 8 {
            png::BitDepth::Eight
        } else {
            png::BitDepth::Sixteen
        });
        e.set_filter(filter);
        let n = w as usize * h as usize * spp * usize::from(bits / 8);
        let data: Vec<u8> = (0..n)
            .map(|i| ((i * 7919) ^ (i / 13) ^ (i >> 5)) as u8)
            .collect();
        let mut wr = e.write_header().unwrap();
        wr.write_image_data(&data).unwrap();
        wr.finish().unwrap();
        out
    }

    /// The general decoder's samples of `bytes`, put into a stack share.
    fn reference<D: Sample>(
        bytes: &[u8],
        cd: usize,
        keep: Option<&[usize]>,
        w: usize,
        h: usize,
    ) -> (Vec<D>, usize) {
        let img = decode_native(bytes, Path::new("t.png"), &ReadOptions::default()).unwrap();
        let cs = img.channels;
        // 8-bit samples widen into a 16-bit stack as the general path widens them.
        let src = D::from_native(img.samples).unwrap();
        let mut dst = vec![D::default(); keep.map_or(w * h, <[usize]>::len) * cd];
        put(&mut dst, &src, cs, cd, keep);
        (dst, cs)
    }

    fn check<D: Sample + std::fmt::Debug>(bits: u8) {
        let (w, h) = (37usize, 23usize);
        // Pixels of rows 3 to 15 only, so the last rows are skipped: a
        // scattered pattern (runs of one to three) and a block (long runs
        // that end at a row's end and start at the next row's start).
        let keep: Vec<usize> = (3 * w..16 * w).filter(|i| (i * 31) % 7 < 3).collect();
        let block: Vec<usize> = (3 * w + 5..16 * w)
            .filter(|i| i % w >= 20 || i % w < 6)
            .collect();
        for spp in 1..=4 {
            for filter in [
                png::Filter::NoFilter,
                png::Filter::Sub,
                png::Filter::Up,
                png::Filter::Avg,
                png::Filter::Paeth,
                png::Filter::Adaptive,
            ] {
                let bytes = encode(w as u32, h as u32, spp, bits, filter);
                for cd in [1, 3] {
                    for k in [None, Some(&keep[..]), Some(&block[..])] {
                        let cs = if spp >= 3 { 3 } else { 1 };
                        let mut got = vec![D::default(); k.map_or(w * h, <[usize]>::len) * cd];
                        let r = stream_into(&bytes, (w, h), cd, &mut got, k);
                        if cs > cd {
                            assert_eq!(r, None);
                            continue;
                        }
                        let (want, wcs) = reference::<D>(&bytes, cd, k, w, h);
                        assert_eq!(r, Some(wcs), "spp {spp} {filter:?} cd {cd}");
                        assert_eq!(
                            got,
                            want,
                            "spp {spp} bits {bits} {filter:?} cd {cd} keep {}",
                            k.is_some()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn rows_equal_the_general_decoder() {
        check::<u8>(8);
        check::<u16>(16);
        // 8-bit files widened into a 16-bit stack.
        check::<u16>(8);
    }

    #[test]
    fn refuses_what_it_does_not_handle() {
        let bytes = encode(8, 8, 3, 16, png::Filter::Sub);
        let mut d8 = vec![0u8; 8 * 8 * 3];
        // A 16-bit file cannot go into an 8-bit stack; floats go the general way.
        assert_eq!(stream_into(&bytes, (8, 8), 3, &mut d8, None), None);
        let mut f = vec![0f32; 8 * 8 * 3];
        assert_eq!(stream_into(&bytes, (8, 8), 3, &mut f, None), None);
        // Another size than the stack's; not a PNG.
        let mut d = vec![0u16; 8 * 8 * 3];
        assert_eq!(
            stream_into(&bytes, (8, 7), 3, &mut d[..8 * 7 * 3], None),
            None
        );
        assert_eq!(stream_into(b"P5 8 8 255\n", (8, 8), 3, &mut d, None), None);
        assert_eq!(stream_into(&bytes, (8, 8), 3, &mut d, None), Some(3));
    }

    #[test]
    fn damage_below_the_mask_is_still_refused() {
        let (w, h) = (64usize, 64usize);
        let bytes = encode(w as u32, h as u32, 1, 16, png::Filter::Paeth);
        let keep: Vec<usize> = (0..4 * w).collect();
        let mut d = vec![0u16; keep.len()];
        assert_eq!(stream_into(&bytes, (w, h), 1, &mut d, Some(&keep)), Some(1));
        // Truncated: the rows needed are there, the end of the file is not.
        let cut = &bytes[..bytes.len() - 20];
        assert_eq!(stream_into(cut, (w, h), 1, &mut d, Some(&keep)), None);
        // One flipped byte in the last chunk before IEND: its CRC fails.
        let mut bad = bytes.clone();
        let at = bad.len() - 12 - 8;
        bad[at] ^= 0x40;
        assert_eq!(stream_into(&bad, (w, h), 1, &mut d, Some(&keep)), None);
        assert!(chunks_intact(&bytes));
        assert!(!chunks_intact(&bad));
    }
}
