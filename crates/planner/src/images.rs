//! Camera images as NoMaD takes them: RGB in [0, 1], resized to the model's square input and
//! normalized with ImageNet's mean and standard deviation.

use std::path::Path;

use candle_core::{Device, Tensor};
use image::RgbImage;
use image::imageops::FilterType;

use crate::PlannerError;

const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// 3 × size × size, normalized. Other sizes are resized (bicubic, as PIL's default).
pub fn to_tensor(image: &RgbImage, size: usize) -> Result<Tensor, PlannerError> {
    let resized;
    let image = if image.width() as usize != size || image.height() as usize != size {
        resized = image::imageops::resize(image, size as u32, size as u32, FilterType::CatmullRom);
        &resized
    } else {
        image
    };
    let mut data = vec![0f32; 3 * size * size];
    for (i, pixel) in image.pixels().enumerate() {
        for c in 0..3 {
            data[c * size * size + i] = (f32::from(pixel[c]) / 255.0 - MEAN[c]) / STD[c];
        }
    }
    Ok(Tensor::from_vec(data, (3, size, size), &Device::Cpu)?)
}

pub fn load(path: &Path) -> Result<RgbImage, PlannerError> {
    let image = image::open(path).map_err(|e| PlannerError::Image(format!("{}: {e}", path.display())))?;
    Ok(image.to_rgb8())
}

/// Context frames (oldest first) stacked on channels: 3·n × size × size.
pub fn stack(frames: &[RgbImage], size: usize) -> Result<Tensor, PlannerError> {
    let tensors = frames.iter().map(|f| to_tensor(f, size)).collect::<Result<Vec<_>, _>>()?;
    Ok(Tensor::cat(&tensors, 0)?)
}
