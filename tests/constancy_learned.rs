//! FFCC and Grey-Pixel: known answers on synthetic sets, determinism, the
//! model file's checks, and three-fold cross-validation on the shared
//! Gehler-Shi thumbnails.

#![allow(clippy::unwrap_used)]

mod common;
use common::data_dir;

use ndarray::Array3;
use photoform::constancy::ffcc::{self, FoldRule, Model, Sample, TrainOptions};
use photoform::constancy::{
    EstimateOptions, Estimator, Method, evaluate, load_constancy_set, read_item, recovery_error,
    recovery_stats,
};
use std::path::Path;

/// A small deterministic generator.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / (1u64 << 53) as f64
    }
}

/// Scenes whose illuminant is a known function of the histogram: the same
/// family of (non-grey, greenish) reflectances under a random light, so
/// the log-chroma histogram is the reflectances' shifted by the light's
/// chroma. Grey-World is biased here; a learned filter is not.
fn synthetic(count: usize, seed: u64) -> Vec<(Array3<f32>, [f64; 3])> {
    let mut r = Lcg(seed);
    (0..count)
        .map(|_| {
            let light = [0.4 + 0.6 * r.next(), 1.0, 0.3 + 0.7 * r.next()];
            let mut img = Array3::<f32>::zeros((24, 24, 3));
            for y in 0..24 {
                for x in 0..24 {
                    // Reflectance: a greenish mean with texture.
                    let base = [
                        0.35 + 0.3 * r.next(),
                        0.6 + 0.3 * r.next(),
                        0.2 + 0.3 * r.next(),
                    ];
                    let shade = 0.3 + 0.6 * r.next();
                    for c in 0..3 {
                        img[[y, x, c]] = (base[c] * light[c] * shade * 0.9) as f32;
                    }
                }
            }
            (img, light)
        })
        .collect()
}

fn samples(set: &[(Array3<f32>, [f64; 3])]) -> Vec<Sample<'_>> {
    set.iter()
        .map(|(i, t)| Sample {
            name: "synthetic",
            image: i.view(),
            truth: *t,
        })
        .collect()
}

/// Held-out errors of a model trained on the synthetic shift set.
fn synthetic_errors(opts: &TrainOptions) -> (ffcc::Model, photoform::constancy::AngularStats) {
    let train_set = synthetic(60, 1);
    let test_set = synthetic(30, 2);
    let model = ffcc::train(&samples(&train_set), opts, "test", &["synthetic".into()]).unwrap();
    let rule = EstimateOptions::default();
    let errs: Vec<f64> = test_set
        .iter()
        .map(|(img, t)| recovery_error(model.estimate(img.view(), &rule).unwrap().rgb, *t).unwrap())
        .collect();
    (model, recovery_stats(&errs).unwrap())
}

#[test]
fn the_filters_alone_learn_the_shift_and_the_gain_map_costs_little() {
    // The illuminant shifts the histogram: filters and bias (translation
    // equivariant) represent that exactly; the gain map, which weights
    // chroma cells differently, costs a little on 60 images of it.
    let (_, pure) = synthetic_errors(&TrainOptions {
        gain_iterations: 0,
        ..Default::default()
    });
    eprintln!("filters and bias only: {pure:?}");
    assert!(pure.mean < 0.5 && pure.max < 1.5, "{pure:?}");
    let (_, full) = synthetic_errors(&TrainOptions::default());
    assert!(full.mean < 1.0 && full.max < 2.0, "{full:?}");
}

#[test]
fn learns_a_known_shift_to_near_zero_error_and_beats_grey_world() {
    let test_set = synthetic(30, 2);
    let (model, s) = synthetic_errors(&TrainOptions::default());
    let rule = EstimateOptions::default();
    let gw: Vec<f64> = test_set
        .iter()
        .map(|(img, t)| {
            recovery_error(
                photoform::constancy::estimate(img.view(), &Method::GreyWorld, &rule).unwrap(),
                *t,
            )
            .unwrap()
        })
        .collect();
    let g = recovery_stats(&gw).unwrap();
    eprintln!("ffcc held out: {s:?}\ngrey-world: {g:?}");
    assert!(s.mean < 1.0 && s.max < 2.0, "{s:?}");
    assert!(g.mean > 10.0 * s.mean, "grey-world {g:?} vs ffcc {s:?}");
    // The confidence is small where the answer is sharp.
    let e = model.estimate(test_set[0].0.view(), &rule).unwrap();
    assert!(e.uncertainty > 0.0 && e.uncertainty < 3.0, "{e:?}");
}

#[test]
fn training_is_deterministic_to_the_byte_and_the_file_round_trips() {
    let set = synthetic(20, 7);
    let opts = TrainOptions {
        bins: 32,
        bin_size: 1.0 / 16.0,
        iterations: 20,
        ..Default::default()
    };
    let a = ffcc::train(&samples(&set), &opts, "cmd", &["x".into()]).unwrap();
    let b = ffcc::train(&samples(&set), &opts, "cmd", &["x".into()]).unwrap();
    let (ba, bb) = (a.to_bytes(), b.to_bytes());
    assert_eq!(ba, bb, "two trainings differ");
    assert!(a.info().training.iterations[1] > 0);
    let back = Model::from_bytes(&ba, Path::new("m.pfcc")).unwrap();
    assert!(back == a, "the model read back differs");
    assert_eq!(back.to_bytes(), ba);
    // And through a file.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.pfcc");
    std::fs::write(&p, &ba).unwrap();
    assert!(Model::read(&p).unwrap() == a);
}

#[test]
fn corrupt_foreign_newer_and_truncated_files_are_clear_errors() {
    let set = synthetic(8, 3);
    let opts = TrainOptions {
        bins: 16,
        bin_size: 1.0 / 8.0,
        convex_iterations: 5,
        ..Default::default()
    };
    let bytes = ffcc::train(&samples(&set), &opts, "", &[])
        .unwrap()
        .to_bytes();
    let p = Path::new("model.pfcc");
    let err = |b: &[u8]| Model::from_bytes(b, p).unwrap_err().to_string();
    let e = err(b"P3\n2 2\n255\n0 0 0 0 0 0 0 0 0 0 0 0\n");
    assert!(
        e.contains("model.pfcc") && e.contains("not a photoform FFCC model"),
        "{e}"
    );
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x10;
    assert!(err(&flipped).contains("checksum"), "{}", err(&flipped));
    assert!(err(&bytes[..bytes.len() - 9]).contains("checksum"));
    assert!(err(&bytes[..12]).contains("not a photoform FFCC model"));
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&3u32.to_le_bytes());
    let e = err(&newer);
    assert!(e.contains("version 3") && e.contains("upgrade"), "{e}");
    assert!(err(&[]).contains("not a photoform FFCC model"));
    // A well-formed file whose header holds an impossible grid or working
    // size (checksums are over the bytes, not the sense).
    let m = Model::from_bytes(&bytes, p).unwrap();
    let remade = |edit: &dyn Fn(&mut ffcc::ModelInfo)| {
        let mut info = m.info().clone();
        edit(&mut info);
        Model::new(
            info,
            m.filters().to_vec(),
            m.bias().to_vec(),
            m.gain().to_vec(),
        )
        .map(|_| ())
        .map_err(|e| e.to_string())
    };
    assert!(remade(&|_| ()).is_ok());
    for (what, edit) in [
        (
            "origin",
            &(|i: &mut ffcc::ModelInfo| i.geometry.origin = [1e300, -1e300])
                as &dyn Fn(&mut ffcc::ModelInfo),
        ),
        ("size", &|i: &mut ffcc::ModelInfo| {
            i.geometry.bin_size = 1e300
        }),
        ("working size 0", &|i: &mut ffcc::ModelInfo| {
            i.working_size = 0
        }),
        ("working size 1099511627776", &|i: &mut ffcc::ModelInfo| {
            i.working_size = 1 << 40
        }),
    ] {
        let e = remade(edit).unwrap_err();
        assert!(e.contains(what), "{what}: {e}");
    }
    // A missing file names itself.
    let e = Model::read(Path::new("/no/such/model.pfcc"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/no/such/model.pfcc"), "{e}");
}

#[test]
fn bad_training_input_is_refused() {
    let set = synthetic(4, 5);
    let mut s = samples(&set);
    assert!(ffcc::train(&s[..1], &TrainOptions::default(), "", &[]).is_err());
    let bad = TrainOptions {
        bins: 48,
        ..Default::default()
    };
    assert!(
        ffcc::train(&s, &bad, "", &[])
            .unwrap_err()
            .to_string()
            .contains("bins")
    );
    s[0].truth = [0.0, 1.0, 1.0];
    assert!(
        ffcc::train(&s, &TrainOptions::default(), "", &[])
            .unwrap_err()
            .to_string()
            .contains("illuminant")
    );
    // Lights far apart need a wider window than 16 bins of 1/64.
    let s = samples(&set);
    let narrow = TrainOptions {
        bins: 16,
        bin_size: 1.0 / 64.0,
        ..Default::default()
    };
    let e = ffcc::train(&s, &narrow, "", &[]).unwrap_err().to_string();
    assert!(e.contains("window"), "{e}");
    // An image with no usable pixel is named.
    let black = Array3::<f32>::zeros((8, 8, 3));
    let mut s = samples(&set);
    s[2].image = black.view();
    s[2].name = "black.npy";
    let e = ffcc::train(&s, &TrainOptions::default(), "", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("training image black.npy (2)"), "{e}");
}

#[test]
fn folds_keep_each_datasets_share() {
    let groups = [0, 0, 0, 0, 0, 0, 1, 1, 1];
    assert_eq!(
        ffcc::folds(&groups, 3, FoldRule::Blocks),
        vec![0, 0, 1, 1, 2, 2, 0, 1, 2]
    );
    assert_eq!(
        ffcc::folds(&groups, 3, FoldRule::Interleaved),
        vec![0, 1, 2, 0, 1, 2, 0, 1, 2]
    );
}

#[test]
fn a_fold_table_gives_each_image_its_published_fold() {
    let src = Path::new("split.csv");
    let stems = ["1_8D5U5524", "2_8D5U5525", "10_IMG_0281", "other"];
    // A published split's layout: a header naming File and Fold, more rows
    // than images, a prefix-free name for the cc2018 `<index>_` files.
    let t = ffcc::folds_from_table(
        "\u{feff}File,R,G,B,Fold\n8D5U5524.tiff,0.3,0.4,0.3,2\n\n# note\n8D5U5525.tiff,0.3,0.4,0.3,10\n\
         IMG_0281.tiff,0.2,0.4,0.3,2\nIMG_0282.tiff,0.2,0.4,0.3,1\nsub/other.png,0.2,0.4,0.3,1\n",
        src,
        &stems,
    )
    .unwrap();
    // Numeric labels in numeric order (10 after 2), only those used.
    assert_eq!(t.labels, ["1", "2", "10"]);
    assert_eq!(t.fold_of, [1, 2, 1, 0]);
    assert_eq!(t.unused, 1);
    // No header: name,fold rows (or whitespace); an exact stem and the
    // prefix rule may both name an image if they agree.
    let t = ffcc::folds_from_table(
        "8D5U5524 b\n1_8D5U5524 b\n2_8D5U5525 a\nIMG_0281 b\nother b\n",
        src,
        &stems,
    )
    .unwrap();
    assert_eq!(
        (t.labels.clone(), t.fold_of.clone()),
        (vec!["a".into(), "b".into()], vec![1, 0, 1, 1])
    );
    let e = ffcc::folds_from_table(
        "8D5U5524 a\n1_8D5U5524 b\n2_8D5U5525 a\nIMG_0281 b\nother b\n",
        src,
        &stems,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("line 2 puts 1_8D5U5524 in fold b, line 1 puts it (8D5U5524) in fold a"),
        "{e}"
    );
    // One separator per file: a `;` table's decimal commas stay in their fields.
    let t = ffcc::folds_from_table(
        "File;R;G;B;Fold\n8D5U5524.tiff;0,3;0,4;0,3;1\n8D5U5525.tiff;0,3;0,4;0,3;2\nIMG_0281;0,2;0,5;0,3;1\nother;0,2;0,5;0,3;3\n",
        src,
        &stems,
    )
    .unwrap();
    assert_eq!(t.fold_of, [0, 1, 0, 2]);
    let err = |text: &str| {
        ffcc::folds_from_table(text, src, &stems)
            .unwrap_err()
            .to_string()
    };
    let e = err("8D5U5524,1\n8D5U5525,2\nIMG_0281,1\n");
    assert!(
        e.contains("split.csv") && e.contains("no fold for 1 of the 4 images: other"),
        "{e}"
    );
    let e = err("name,fold\n8D5U5524,1\n8D5U5525,2\nIMG_0281,1\nother,1\nother.png,2\n");
    assert!(
        e.contains("line 6: other is in fold 2, but line 5 put it in fold 1"),
        "{e}"
    );
    let e = err("8D5U5524,1,3\n");
    assert!(
        e.contains("line 1") && e.contains("3 fields; expected two, a name and a fold"),
        "{e}"
    );
    let e = err("\"a,b\",1\n");
    assert!(
        e.contains("line 1") && e.contains("a quoted field holding the separator ','"),
        "{e}"
    );
    let e = err("8D5U5524,1\n8D5U5525,1\nIMG_0281,1\nother,1\n");
    assert!(e.contains("every image is in fold 1"), "{e}");
    let e = err("File,Fold\n8D5U5524\n");
    assert!(
        e.contains("line 2") && e.contains("1 fields; expected 2, as the header has"),
        "{e}"
    );
    let e = err("8D5U5524,\n");
    assert!(e.contains("empty name or fold"), "{e}");
    // One fold per integer value; quoted fields; a name column found
    // beside a leading fold column.
    let t = ffcc::folds_from_table(
        "\"Fold\";\"Path\"\n01;\"8D5U5524.png\"\n+1;8D5U5525\n2;IMG_0281\n1;other\n",
        src,
        &stems,
    )
    .unwrap();
    assert_eq!(
        (t.labels.clone(), t.fold_of.clone()),
        (vec!["1".into(), "2".into()], vec![0, 0, 1, 0])
    );
    let e = err("fold\n1\n2\n");
    assert!(
        e.contains("line 1") && e.contains("no column of names"),
        "{e}"
    );
    let e = err("# nothing\n\n");
    assert!(e.contains("no rows"), "{e}");
    // A row may not stand for several images (`a` for `1_a` and `2_a`).
    let e = ffcc::folds_from_table("a,1\nb,2\n", src, &["1_a", "2_a", "b"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 1: a matches 2 images (1_a, 2_a)"), "{e}");
}

#[test]
fn a_fold_table_tells_two_datasets_images_of_one_name_apart() {
    let src = Path::new("split.csv");
    // Two cameras' folders, each with a `0001` and a `0002` (one with the
    // cc2018 index prefix), and a name of its own.
    let images = [
        ("canon", "0001"),
        ("canon", "0002"),
        ("nikon", "1_0001"),
        ("nikon", "0002"),
        ("nikon", "only"),
    ];
    let table = |text: &str| ffcc::folds_from_table_in(text, src, &images);
    let err = |text: &str| table(text).unwrap_err().to_string();
    // Folders before the dataset's, a Windows separator, a folder naming no
    // dataset (ignored), a row for no image here.
    let t = table(
        "name,fold\ncanon/0001.png,1\nnikon/0001.png,2\ndata/canon/0002.tiff,2\n\
         nikon\\0002,1\nelsewhere/only.png,1\nother/0003,2\n",
    )
    .unwrap();
    assert_eq!((t.fold_of, t.unused), (vec![0, 1, 1, 0, 0], 1));
    // A row that agrees with an image's own row is not "unused" (`0001`
    // reaches both datasets' images, which their own rows put in its fold).
    let t =
        table("canon/0001,1\n0001,1\ncanon/0002,2\nnikon/0001,1\nnikon/0002,1\nonly,2\nnone,1\n")
            .unwrap();
    assert_eq!((t.fold_of, t.unused), (vec![0, 1, 0, 0, 1], 1));
    // A bare name reaching both datasets' images is refused, with the hint.
    let e = err("0001,1\n0002,2\nonly,1\n");
    assert!(
        e.contains("line 1: 0001 matches 2 images (canon/0001, nikon/1_0001)")
            && e.contains("name the dataset's folder before it, as canon/0001"),
        "{e}"
    );
    // A dataset's row and a bare row reaching one image must agree.
    let e = err("canon/0001,1\nnikon/0001,2\n0002,2\ncanon/0002,1\nonly,1\n");
    assert!(
        e.contains("line 4 puts canon/0002 in fold 1, line 3 puts it (0002) in fold 2"),
        "{e}"
    );
    let e = err("canon/0001,1\ncanon/0002,2\nonly,1\n");
    assert!(
        e.contains("no fold for 2 of the 5 images: nikon/1_0001, nikon/0002")
            && e.contains("a folder named as a dataset's keeps the row to that dataset"),
        "{e}"
    );
    // One dataset: folders naming no dataset are ignored, as by
    // `folds_from_table`, and its images are named without it.
    let e = ffcc::folds_from_table_in(
        "x/canon-old/0001,1\n",
        src,
        &[("canon", "0001"), ("canon", "b")],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no fold for 1 of the 2 images: b ("), "{e}");
}

#[test]
fn a_version_1_file_reads_with_a_gain_of_one_and_writes_back_unchanged() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus/ffcc_model/small.pfcc");
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(
        &bytes[8..12],
        &1u32.to_le_bytes(),
        "the seed is a version-1 file"
    );
    let m = Model::from_bytes(&bytes, &path).unwrap();
    assert_eq!(m.info().version, 1);
    assert!(m.gain().iter().all(|&g| g == 1.0));
    assert_eq!(m.info().training.options.gain_iterations, 0);
    assert_eq!(
        m.to_bytes(),
        bytes,
        "a version-1 model is written back as it was"
    );
    // A version-1 model with a gain other than 1 cannot be built.
    let mut gain = m.gain().to_vec();
    gain[0] = 2.0;
    let e = Model::new(
        m.info().clone(),
        m.filters().to_vec(),
        m.bias().to_vec(),
        gain,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("version 1"), "{e}");
}

#[test]
fn the_gain_stage_lowers_the_training_objective_and_is_stored() {
    let set = synthetic(24, 5);
    let base = TrainOptions {
        bins: 32,
        bin_size: 1.0 / 16.0,
        gain_iterations: 0,
        ..Default::default()
    };
    let without = ffcc::train(&samples(&set), &base, "", &[]).unwrap();
    let with = ffcc::train(
        &samples(&set),
        &TrainOptions {
            gain_iterations: 100,
            ..base
        },
        "",
        &[],
    )
    .unwrap();
    assert!(without.gain().iter().all(|&g| g == 1.0));
    assert!(
        with.gain().iter().any(|&g| (g - 1.0).abs() > 1e-4),
        "the gain map stayed at 1"
    );
    assert!(with.info().training.gain_iterations > 0);
    assert!(
        with.info().training.objective <= without.info().training.objective,
        "{} > {}",
        with.info().training.objective,
        without.info().training.objective
    );
    let back = Model::from_bytes(&with.to_bytes(), Path::new("g.pfcc")).unwrap();
    assert!(back == with);
    assert_eq!(back.info().version, ffcc::FORMAT_VERSION);
}

#[test]
fn the_built_in_model_is_small_documented_and_loads() {
    let m = Model::builtin().unwrap();
    let info = m.info();
    assert_eq!(info.training.datasets, vec!["cc2018-dev", "cc2018-5d"]);
    assert_eq!(info.training.images, 327);
    assert!(
        info.training
            .command
            .starts_with("photoform constancy train cc2018-dev cc2018-5d")
    );
    assert!(m.to_bytes().len() < 300_000);
    // Its options are the defaults the README documents.
    assert_eq!(info.training.options, TrainOptions::default());
}

#[test]
fn cc2018_three_fold_cross_validation_and_the_table() {
    let Some(data) = data_dir() else { return };
    let sets = [
        load_constancy_set(&data.join("cc2018-dev")).unwrap(),
        load_constancy_set(&data.join("cc2018-5d")).unwrap(),
    ];
    let mut images = Vec::new();
    let mut truths = Vec::new();
    let mut groups = Vec::new();
    for (g, s) in sets.iter().enumerate() {
        for it in &s.items {
            images.push(read_item(it, false).unwrap());
            truths.push(it.truth);
            groups.push(g);
        }
    }
    assert_eq!(images.len(), 327);
    let samples: Vec<Sample<'_>> = images
        .iter()
        .zip(&truths)
        .map(|(i, t)| Sample {
            name: "synthetic",
            image: i.view(),
            truth: *t,
        })
        .collect();
    let opts = TrainOptions::default();
    let fold_of = ffcc::folds(&groups, 3, FoldRule::Blocks);
    let est = ffcc::cross_validate(&samples, &fold_of, &opts).unwrap();
    let errs: Vec<f64> = est
        .iter()
        .zip(&truths)
        .map(|(e, t)| recovery_error(e.rgb, *t).unwrap())
        .collect();
    let ffcc_stats = recovery_stats(&errs).unwrap();
    // The learning-free family on the same 327 images.
    let mut both = sets[0].clone();
    both.items.extend(sets[1].items.iter().cloned());
    let mut methods: Vec<Estimator> = Method::all().into_iter().map(Into::into).collect();
    methods.truncate(7);
    let table = evaluate(&both, &methods, &EstimateOptions::default(), false).unwrap();
    for r in &table {
        eprintln!("{:40} {:?}", r.method, r.stats);
    }
    eprintln!("ffcc 3-fold: {ffcc_stats:?}");
    let sog = table
        .iter()
        .find(|r| r.method.starts_with("shades-of-grey"))
        .unwrap()
        .stats;
    // Measured 2.55 / 1.52 (blocks, index order); a regression guard, and far below SoG.
    assert!(
        ffcc_stats.mean < 2.65 && ffcc_stats.median < 1.75,
        "{ffcc_stats:?}"
    );
    assert!(ffcc_stats.mean < 0.7 * sog.mean && ffcc_stats.median < 0.7 * sog.median);
    // The confidence means something: the least certain third is worse.
    let mut by_unc: Vec<(f64, f64)> = est
        .iter()
        .zip(&errs)
        .map(|(e, r)| (e.uncertainty, *r))
        .collect();
    by_unc.sort_by(|a, b| a.0.total_cmp(&b.0));
    let third = by_unc.len() / 3;
    let mean = |s: &[(f64, f64)]| s.iter().map(|p| p.1).sum::<f64>() / s.len() as f64;
    let (sure, unsure) = (
        mean(&by_unc[..third]),
        mean(&by_unc[by_unc.len() - third..]),
    );
    eprintln!("error of the most certain third {sure:.2}, of the least certain {unsure:.2}");
    assert!(unsure > 1.5 * sure, "{sure} vs {unsure}");
    // Grey-pixel beats grey-world on these.
    let gp = table
        .iter()
        .find(|r| r.method.starts_with("grey-pixel"))
        .unwrap()
        .stats;
    let gw = table[0].stats;
    assert!(
        gp.mean < gw.mean && gp.median < gw.median,
        "{gp:?} vs {gw:?}"
    );
}
