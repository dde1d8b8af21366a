//! NoMaD against outputs of the official implementation (tests/fixtures/README.md).

use std::path::{Path, PathBuf};

use quadnav_planner::nomad::read_weights;
use quadnav_planner::verify::verify;
use quadnav_planner::{Nomad, PlannerError};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

#[test]
fn reproduces_every_reference_output() {
    let model = Nomad::load(&fixture("nomad_weights_f16.safetensors")).unwrap();
    let result = verify(&model, &fixture("nomad_io.safetensors")).unwrap();
    for (name, error) in &result.outputs {
        assert!(*error < 1e-4, "{name}: relative error {error:e}");
    }
    for name in
        ["vision_encoding", "vision_encoding_no_mask", "distance", "unet_noise_pred_t4", "denoise_final", "actions"]
    {
        assert!(result.outputs.contains_key(name), "{name} was checked");
    }
}

#[test]
fn reads_pytorch_files_as_the_safetensors_hold_them() {
    let pth = read_weights(&fixture("nomad_subset.pth")).unwrap();
    let all = read_weights(&fixture("nomad_weights_f16.safetensors")).unwrap();
    assert!(pth.contains_key("dist_pred_net.network.0.weight"));
    for (name, tensor) in &pth {
        let diff = (tensor - &all[name]).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0, "{name}");
    }
}

#[test]
fn refuses_missing_or_misshapen_tensors_by_name() {
    let dir = std::env::temp_dir().join(format!("quadnav-planner-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut tensors = read_weights(&fixture("nomad_weights_f16.safetensors")).unwrap();
    tensors.remove("vision_encoder.compress_goal_enc.bias");
    let missing = dir.join("missing.safetensors");
    candle_core::safetensors::save(&tensors, &missing).unwrap();
    let err = Nomad::load(&missing).err().unwrap().to_string();
    assert!(err.contains("vision_encoder.compress_goal_enc.bias"), "{err}");

    let name = "noise_pred_net.final_conv.1.weight";
    tensors.insert(
        name.into(),
        candle_core::Tensor::zeros((3, 64, 1), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
    );
    tensors.insert(
        "vision_encoder.compress_goal_enc.bias".into(),
        candle_core::Tensor::zeros(256, candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
    );
    let misshapen = dir.join("misshapen.safetensors");
    candle_core::safetensors::save(&tensors, &misshapen).unwrap();
    let err = Nomad::load(&misshapen).err().unwrap().to_string();
    assert!(err.contains(name) && err.contains("shape"), "{err}");

    let garbage = dir.join("garbage.pth");
    std::fs::write(&garbage, b"not a pickle").unwrap();
    assert!(matches!(Nomad::load(&garbage), Err(PlannerError::Weights(_))));
    std::fs::remove_dir_all(&dir).ok();
}

fn picture(seed: u8) -> image::RgbImage {
    image::RgbImage::from_fn(120, 90, |x, y| {
        image::Rgb([(x as u8).wrapping_mul(seed), (y as u8).wrapping_add(seed), seed.wrapping_mul(37)])
    })
}

#[test]
fn streaming_plans_equal_plans_from_scratch_and_exploring_has_no_distance() {
    use quadnav_planner::plan::StreamingPlanner;
    use rand::SeedableRng;
    let model = Nomad::load(&fixture("nomad_weights_f16.safetensors")).unwrap();
    let frames: Vec<_> = (1..=6).map(picture).collect();
    let goal = picture(40);
    let mut streaming = StreamingPlanner::new(&model);
    for frame in &frames {
        streaming.push(frame).unwrap();
        // Plans along the way compute and keep the tokens of the frames seen so far.
        streaming.plan(None, 2, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1)).unwrap();
    }
    let streamed = streaming.plan(Some(&goal), 4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(9)).unwrap();
    let fresh = model.plan(&frames[2..], Some(&goal), 4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(9)).unwrap();
    assert_eq!(streamed.waypoints.len(), 4);
    assert_eq!(streamed.waypoints[0].len(), 8);
    let (a, b) = (streamed.distance.unwrap(), fresh.distance.unwrap());
    assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "distance {a} vs {b}");
    for (s, f) in streamed.waypoints.iter().flatten().zip(fresh.waypoints.iter().flatten()) {
        assert!((s[0] - f[0]).abs() < 1e-3 && (s[1] - f[1]).abs() < 1e-3, "{s:?} vs {f:?}");
    }
    let exploring = model.plan(&frames[..1], None, 3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(2)).unwrap();
    assert!(exploring.distance.is_none() && exploring.waypoints.len() == 3);
}

#[test]
fn gradients_reach_every_parameter_of_the_forward_pass() {
    use candle_core::{DType, Device, Tensor, Var};
    use candle_nn::{VarBuilder, VarMap};
    // The reference weights as trainable variables.
    let varmap = VarMap::new();
    {
        let mut data = varmap.data().lock().unwrap();
        for (name, tensor) in read_weights(&fixture("nomad_weights_f16.safetensors")).unwrap() {
            data.insert(name, Var::from_tensor(&tensor).unwrap());
        }
    }
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = Nomad::new(quadnav_planner::NomadConfig::default(), vb).unwrap();
    let io = candle_core::safetensors::load(fixture("nomad_io.safetensors"), &Device::Cpu).unwrap();
    let encoding = model.encode(&io["obs_img"], &io["goal_img"], &[false, true]).unwrap();
    let steps = Tensor::new(&[4u32, 4], &Device::Cpu).unwrap();
    let noise = model.predict_noise(&io["unet_sample"], &steps, &encoding).unwrap();
    // The differentiable paths (composed layer norm, softmax and GroupNorm, the transposed
    // convolution as an ordinary one) compute what the fast ones do.
    let close = |ours: &Tensor, name: &str| {
        let reference = &io[name];
        let diff = (ours - reference).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        let scale = reference.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-4 * scale, "{name}: {diff} of {scale}");
    };
    close(&encoding, "vision_encoding");
    close(&noise, "unet_noise_pred_t4");
    let loss = (noise.sqr().unwrap().mean_all().unwrap()
        + model.distance(&encoding).unwrap().sqr().unwrap().mean_all().unwrap())
    .unwrap();
    let grads = loss.backward().unwrap();
    let data = varmap.data().lock().unwrap();
    // Everything but what the forward pass never uses (the classifiers, the template layer).
    let unused =
        |name: &str| name.contains("._fc.") || name.contains(".sa_layer.") || name.contains("positional_encoding");
    let mut missing = Vec::new();
    for (name, var) in data.iter().filter(|(n, _)| !unused(n)) {
        match grads.get(var.as_tensor()) {
            Some(g) if g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0 => {}
            _ => missing.push(name.clone()),
        }
    }
    missing.sort();
    assert!(
        missing.is_empty(),
        "no gradient for {} parameters, e.g. {:?}",
        missing.len(),
        &missing[..missing.len().min(8)]
    );
}
