//! The AVX-512 kernels' own tables and stores: permutation tables
//! consistent, streamed stores equal to ordinary ones at every alignment.

#![allow(clippy::unwrap_used)]

use super::*;

#[test]
fn permutation_tables_are_consistent() {
    // Gather: channel c, pixel i comes from byte 3i + c.
    for c in 0..3 {
        for i in 0..64 {
            let p = 3 * i + c;
            let [f, s] = GATHER[c];
            let from = if s[i] >= 64 {
                128 + (s[i] - 64) as usize
            } else {
                f[s[i] as usize] as usize
            };
            assert_eq!(from, p);
        }
    }
    // The packed positions are a permutation of 0..64.
    let mut seen = [false; 64];
    for p in 0..64 {
        seen[packed_position(p)] = true;
    }
    assert!(seen.iter().all(|&x| x));
}

/// Streamed and ordinary stores give the same output for every start
/// alignment of the destination and lengths with heads, full steps and tails.
#[test]
fn streamed_stores_equal_ordinary_ones() {
    if !available() {
        eprintln!("skipping: no AVX-512 here");
        return;
    }
    let n = 3 * 1000;
    let src8: Vec<u8> = (0..n).map(|i| ((i * 7919 + i / 3) % 256) as u8).collect();
    let srcf: Vec<f32> = src8.iter().map(|&v| v as f32 / 255.0 - 0.01).collect();
    let k8 = [
        U8Kernel::Hsv {
            hue_factor: 0.5,
            period: 180.0,
        },
        U8Kernel::Hsl {
            hue_factor: 0.5,
            period: 180.0,
            hls: true,
        },
        U8Kernel::Affine {
            m: [[0.3, 0.5, 0.2], [-0.1, -0.3, 0.4], [0.5, -0.4, -0.1]],
            o: [0.0, 128.0, 128.0],
        },
    ];
    let kf = [
        F32Kernel::Hsv {
            opencv: true,
            hue_scale: 1.0,
        },
        F32Kernel::Hsl {
            hls: false,
            hue_scale: 1.0,
        },
    ];
    for off in 0..64 {
        for len in [
            0,
            3,
            3 * 17,
            3 * 63,
            3 * 64,
            3 * 65,
            3 * 200,
            n - 3 * off.min(300),
        ] {
            for k in &k8 {
                let mut a = vec![MaybeUninit::new(0u8); n + 64];
                let mut b = vec![MaybeUninit::new(1u8); n + 64];
                // SAFETY: the test machine has the features (checked above).
                unsafe {
                    task_u8(&src8[..len], &mut a[off..off + len], k, false, false);
                    task_u8(&src8[..len], &mut b[off..off + len], k, false, true);
                }
                let a: Vec<u8> = a[off..off + len]
                    .iter()
                    .map(|v| unsafe { v.assume_init() })
                    .collect();
                let b: Vec<u8> = b[off..off + len]
                    .iter()
                    .map(|v| unsafe { v.assume_init() })
                    .collect();
                assert_eq!(a, b, "u8 {k:?} offset {off} length {len}");
            }
            let lab = LabKernel {
                decode: true,
                xyz: crate::colour::scalar::XYZ_FROM_RGB,
                lab: Some((crate::colour::scalar::D65, crate::colour::scalar::LAB_EXACT)),
            };
            {
                let mut a = vec![MaybeUninit::new(0f32); n + 64];
                let mut b = vec![MaybeUninit::new(1f32); n + 64];
                // SAFETY: as above.
                unsafe {
                    task_lab(&srcf[..len], &mut a[off..off + len], &lab, false, false);
                    task_lab(&srcf[..len], &mut b[off..off + len], &lab, false, true);
                }
                let a: Vec<u32> = a[off..off + len]
                    .iter()
                    .map(|v| unsafe { v.assume_init() }.to_bits())
                    .collect();
                let b: Vec<u32> = b[off..off + len]
                    .iter()
                    .map(|v| unsafe { v.assume_init() }.to_bits())
                    .collect();
                assert_eq!(a, b, "lab offset {off} length {len}");
            }
            for k in &kf {
                let mut a = vec![MaybeUninit::new(0f32); n + 64];
                let mut b = vec![MaybeUninit::new(1f32); n + 64];
                // SAFETY: as above.
                unsafe {
                    task_f32(&srcf[..len], &mut a[off..off + len], k, true, false);
                    task_f32(&srcf[..len], &mut b[off..off + len], k, true, true);
                }
                let a: Vec<u32> = a[off..off + len]
                    .iter()
                    .map(|v| unsafe { v.assume_init() }.to_bits())
                    .collect();
                let b: Vec<u32> = b[off..off + len]
                    .iter()
                    .map(|v| unsafe { v.assume_init() }.to_bits())
                    .collect();
                assert_eq!(a, b, "f32 {k:?} offset {off} length {len}");
            }
        }
    }
}
