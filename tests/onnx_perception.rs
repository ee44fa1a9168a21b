//! The learned perception on onnxruntime: the exported affordance and descriptor nets give the
//! candle nets' heatmaps and features within 1e-4 on rendered frames, and the pipeline picks
//! the same keypoints; foreign models of another stride and channel count run through the
//! contract (the pipeline upsamples them), and models that break it are refused by name.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use afford2act::config::task::Split;
use afford2act::keypoints::onnx::{OnnxAffordance, OnnxFeatures};
use afford2act::keypoints::text::TextEncoder;
use afford2act::keypoints::{Affordance, DenseFeatures, PerceptionSpec, PipelineConfig, Roi};
use afford2act::render::Renderer;
use afford2act::sim::view::{SceneView, observe};
use afford2act::task::episode;
use afford2act::types::Observation;

/// A fresh scratch directory, removed when the guard drops (a failing test's too).
fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("a2a_onnxp_{name}_")).tempdir().unwrap()
}

/// The shipped nets exported into `dir` (a copy of `models/`).
fn exported(dir: &Path) -> (PathBuf, PathBuf) {
    for f in ["affordance.safetensors", "descriptors.safetensors"] {
        std::fs::copy(common::path("models").join(f), dir.join(f)).unwrap();
    }
    let st = Command::new("python3").arg(common::path("scripts/export_onnx.py")).arg("--perception").arg(dir).status().expect("python3 runs");
    assert!(st.success(), "export failed (scripts/setup.sh installs onnx)");
    (dir.join("affordance.onnx"), dir.join("descriptors.onnx"))
}

fn frames() -> Vec<(String, Observation)> {
    let mut r = Renderer::new(Default::default()).expect("a wgpu adapter");
    let mut out = Vec::new();
    for (name, split, seed) in [("stir", Split::Unseen, 3u64), ("lift", Split::Novel, 7), ("cut", Split::Seen, 11)] {
        let (t, scene, robot) = common::setup(name);
        let (world, _, _) = episode::reset(&t, &scene, &robot, split, 0, seed).unwrap();
        let mut view = SceneView::new(&mut r, &world);
        out.push((name.to_string(), observe(&mut r, &mut view, &world, true, false).unwrap()));
    }
    out
}

fn worst(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn onnx_heatmaps_features_and_keypoints_equal_the_candle_nets() {
    // The committed exports are what the script makes of the committed weights, byte for byte.
    let scratch = tmp("parity");
    let dir = scratch.path().to_path_buf();
    let (aff, feat) = exported(&dir);
    for (made, shipped) in [(&aff, "models/affordance.onnx"), (&feat, "models/descriptors.onnx")] {
        assert!(std::fs::read(made).unwrap() == std::fs::read(common::path(shipped)).unwrap(), "{shipped} is stale: re-run scripts/export_onnx.py --perception models");
    }
    let mut candle_aff = afford2act::keypoints::registry::affordance("learned").unwrap();
    let mut candle_feat = afford2act::keypoints::registry::features("learned").unwrap();
    let mut onnx_aff = OnnxAffordance::load(&aff, TextEncoder::installed().unwrap()).unwrap();
    let mut onnx_feat = OnnxFeatures::load(&feat).unwrap();
    assert_eq!(onnx_feat.channels(), 16);
    let spec = |p: &str| PerceptionSpec { perception: p.into(), tracker: "lk".into(), config: PipelineConfig::default() };
    for (task, obs) in frames() {
        let (w, h) = (obs.frame.width, obs.frame.height);
        for roi in [Roi::full(w, h), Roi { x0: 37, y0: 60, x1: 170, y1: 141 }] {
            let prompts = vec!["hold".to_string(), "cut_with".to_string()];
            let a = candle_aff.predict_all(&obs, &prompts, roi).unwrap();
            let b = onnx_aff.predict_all(&obs, &prompts, roi).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!(worst(&x.data, &y.data) < 1e-4, "{task} heatmap differs by {}", worst(&x.data, &y.data));
            }
            let fa = candle_feat.compute(&obs, roi).unwrap();
            let fb = onnx_feat.compute(&obs, roi).unwrap();
            assert_eq!((fa.width, fa.height, fa.dim), (fb.width, fb.height, fb.dim));
            assert!(worst(&fa.data, &fb.data) < 1e-4, "{task} features differ by {}", worst(&fa.data, &fb.data));
        }
    }
    // The whole first frame through the pipeline (`--perception onnx` reads the shipped
    // exports): reference anchors and matches agree.
    let (t, scene, robot) = common::setup("stir");
    let mut r = Renderer::new(Default::default()).unwrap();
    let mut learned = spec("learned").build().unwrap();
    let mut onnx = spec("onnx").build().unwrap();
    let (ra, _) = afford2act::jobs::keypoints::reference(&t, &scene, &robot, &mut learned, &mut r).unwrap();
    let (rb, _) = afford2act::jobs::keypoints::reference(&t, &scene, &robot, &mut onnx, &mut r).unwrap();
    let px = |r: &afford2act::keypoints::Reference| r.anchors.iter().map(|a| a.pixel).collect::<Vec<_>>();
    assert_eq!(px(&ra), px(&rb), "reference anchors");
    let (world, _, _) = episode::reset(&t, &scene, &robot, Split::Unseen, 1, 9).unwrap();
    let mut view = SceneView::new(&mut r, &world);
    let obs = observe(&mut r, &mut view, &world, true, false).unwrap();
    let ma: Vec<[f32; 2]> = learned.start(&obs, &ra).unwrap().matches.iter().map(|m| m.pixel).collect();
    let mb: Vec<[f32; 2]> = onnx.start(&obs, &ra).unwrap().matches.iter().map(|m| m.pixel).collect();
    assert_eq!(ma, mb, "first-frame matches");
}

/// Writes a small foreign model with python's onnx: see `scripts/foreign_models.py`.
fn foreign(dir: &Path, kind: &str) -> PathBuf {
    let out = dir.join(format!("{kind}.onnx"));
    let st = Command::new("python3").arg(common::path("scripts/foreign_models.py")).arg(kind).arg(&out).status().expect("python3 runs");
    assert!(st.success(), "foreign model {kind}");
    out
}

#[test]
fn foreign_models_adapt_through_the_contract_or_are_refused_by_name() {
    let scratch = tmp("foreign");
    let dir = scratch.path().to_path_buf();
    let obs = frames().remove(0).1;
    let (w, h) = (obs.frame.width, obs.frame.height);
    // Features at stride 4 with 8 channels: upsampled to the frame, normalised, 8-d.
    let mut f = OnnxFeatures::load(&foreign(&dir, "features_stride4_c8")).unwrap();
    let map = f.compute(&obs, Roi { x0: 40, y0: 48, x1: 120, y1: 112 }).unwrap();
    assert_eq!((map.width, map.height, map.dim), (w, h, 8));
    let i = (80 * w + 80) as usize * 8;
    let norm: f32 = map.data[i..i + 8].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-4, "descriptor norm {norm}");
    // An affordance heatmap at stride 2: upsampled, values still in [0, 1].
    let mut a = OnnxAffordance::load(&foreign(&dir, "affordance_stride2"), TextEncoder::installed().unwrap()).unwrap();
    let hm = a.predict(&obs, "hold", Roi::full(w, h)).unwrap();
    assert_eq!((hm.width, hm.height), (w, h));
    assert!(hm.data.iter().all(|v| (0.0..=1.0).contains(v)) && hm.data.iter().any(|v| *v > 0.0));
    // Refusals name the file and the tensor.
    let e = OnnxFeatures::load(&foreign(&dir, "features_rank3")).err().unwrap().to_string();
    assert!(e.contains("features_rank3.onnx") && e.contains("output 'features'") && e.contains("expected [1, ?, ?, ?]"), "{e}");
    let e = OnnxAffordance::load(&foreign(&dir, "affordance_no_text"), TextEncoder::installed().unwrap()).err().unwrap().to_string();
    assert!(e.contains("affordance_no_text.onnx") && e.contains("input 'text'") && e.contains("is missing"), "{e}");
    let e = OnnxFeatures::load(&foreign(&dir, "features_grey")).err().unwrap().to_string();
    assert!(e.contains("input 'rgb'") && e.contains("has shape [1, 1, ?, ?], expected [1, 3, ?, ?]"), "{e}");
    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"garbage").unwrap();
    let e = OnnxFeatures::load(&corrupt).err().unwrap().to_string();
    assert!(e.contains("corrupt.onnx") && e.contains("not a loadable ONNX model"), "{e}");
}
