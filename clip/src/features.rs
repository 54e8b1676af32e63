//! Embeddings built on the model's features, as the coordinator uses them.

use candle_core::{bail, Result, Tensor, D};

use crate::model::ClipModel;

/// Rows L2-normalised: `t [.., P]` -> `t / ||t||` over the last axis (a zero row stays zero-safe: the norm is
/// floored at 1e-12, as `torch.nn.functional.normalize`).
pub fn unit(t: &Tensor) -> Result<Tensor> {
    let norm = t.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.clamp(1e-12, f64::INFINITY)?;
    t.broadcast_div(&norm)
}

/// The scene embedding `f_t` of the paper's phase head (Sec. IV-D): for V camera views, each preprocessed
/// `[B, 3, S, S]` (see [`ClipModel::preprocess`]), the L2-normalised mean of the L2-normalised image features
/// of the views -> `[B, projection_dim]`, unit rows.
///
/// Normalising each view first gives every camera the same weight whatever its feature norm; normalising the
/// mean puts `f_t` on the sphere the text features are compared on (`<f_t, e_k>` is a cosine). The V views go
/// through the vision tower as one batch of `V * B` images.
pub fn scene_embedding(model: &ClipModel, views: &[Tensor]) -> Result<Tensor> {
    if views.is_empty() {
        bail!("scene_embedding: no views");
    }
    let dims = views[0].dims().to_vec();
    if let Some((i, v)) = views.iter().enumerate().find(|(_, v)| v.dims() != dims.as_slice()) {
        bail!("scene_embedding: view {i} has shape {:?}, view 0 has {dims:?}", v.dims());
    }
    let b = views[0].dim(0)?;
    let all = Tensor::cat(views, 0)?;
    let f = unit(&model.image_features(&all)?)?;
    let p = f.dim(1)?;
    let mean = f.reshape((views.len(), b, p))?.mean(0)?;
    unit(&mean)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ClipConfig;
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};

    #[test]
    fn unit_rows_have_norm_one() {
        let t = Tensor::new(&[[3f32, 4.0], [0.0, 0.0]], &Device::Cpu).unwrap();
        let u = unit(&t).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(u, [[0.6, 0.8], [0.0, 0.0]]);
    }

    #[test]
    fn scene_embedding_is_the_normalised_mean_of_normalised_views() {
        let cfg = ClipConfig::tiny();
        let varmap = VarMap::new();
        let model = ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg).unwrap();
        let s = cfg.vision.image_size;
        let views: Vec<Tensor> =
            (0..3).map(|_| Tensor::randn(0f32, 1.0, (2, 3, s, s), &Device::Cpu).unwrap()).collect();
        let f = scene_embedding(&model, &views).unwrap();
        assert_eq!(f.dims(), &[2, cfg.projection_dim]);
        // By hand, one view at a time.
        let per_view: Vec<Tensor> = views.iter().map(|v| unit(&model.image_features(v).unwrap()).unwrap()).collect();
        let sum = (per_view[0].clone() + &per_view[1]).unwrap().add(&per_view[2]).unwrap();
        let want = unit(&sum).unwrap();
        let diff: f32 = (f.clone() - want).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap();
        assert!(diff < 1e-5, "{diff}");
        let norms: Vec<f32> = f.sqr().unwrap().sum(1).unwrap().to_vec1().unwrap();
        assert!(norms.iter().all(|n| (n - 1.0).abs() < 1e-5), "{norms:?}");
        // One view: its own unit features.
        let one = scene_embedding(&model, &views[..1]).unwrap();
        let diff: f32 = (one - &per_view[0]).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap();
        assert!(diff < 1e-5);
        assert!(scene_embedding(&model, &[]).is_err());
        let odd = Tensor::zeros((1, 3, s, s), DType::F32, &Device::Cpu).unwrap();
        assert!(scene_embedding(&model, &[views[0].clone(), odd]).is_err());
    }
}
