//! Naive NCHW reference implementations in f64: the test oracle of the fast engine, and the
//! Rust transcription of the numpy forward pass in `docs/model-format.md`.
//!
//! Everything here reads PyTorch-layout tensors (conv `[out, in, kh, kw]`, linear
//! `[out, in]`) straight from a safetensors file's bytes, independently of
//! [`crate::model`]'s loader, and loops over indices exactly as the numpy script does.

use std::collections::HashMap;

use crate::engine::{NetworkConfig, OutputActivation, Pool};
use crate::model::Normalization;

/// A tensor as read from a file: PyTorch shape and f64 data (row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major data.
    pub data: Vec<f64>,
}

/// Everything the reference forward needs, read directly from safetensors bytes.
#[derive(Clone, Debug)]
pub struct RefModel {
    /// Tensors by name.
    pub tensors: HashMap<String, Tensor>,
    /// `architecture` metadata.
    pub config: NetworkConfig,
    /// `normalization` metadata.
    pub normalization: Normalization,
}

impl RefModel {
    /// Parses a model file's bytes with the `safetensors` crate and `serde_json` only.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
        let (_, header) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
        let meta = header.metadata().clone().ok_or("no metadata")?;
        let config = serde_json::from_str(meta.get("architecture").ok_or("no architecture")?)
            .map_err(|e| e.to_string())?;
        let normalization =
            serde_json::from_str(meta.get("normalization").ok_or("no normalization")?)
                .map_err(|e| e.to_string())?;
        let mut tensors = HashMap::new();
        for (name, view) in st.iter() {
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
                .collect();
            tensors.insert(name.to_string(), Tensor { shape: view.shape().to_vec(), data });
        }
        Ok(Self { tensors, config, normalization })
    }

    fn t(&self, name: &str) -> &Tensor {
        &self.tensors[name]
    }

    /// One sample's forward pass (raw grid `[H][W]` and side values), de-normalised outputs.
    pub fn forward(&self, grid: &[f32], side: &[f32]) -> Vec<f64> {
        let c = &self.config;
        let n = &self.normalization;
        let (mut h, mut w) = (c.input_height, c.input_width);
        let gscale = if n.grid_max > n.grid_min {
            1.0 / (n.grid_max as f64 - n.grid_min as f64)
        } else {
            0.0
        };
        // x: [C=1][H][W]
        let mut x: Vec<f64> =
            grid[..h * w].iter().map(|&v| (v as f64 - n.grid_min as f64) * gscale).collect();
        let mut ch = 1;
        for (i, spec) in c.conv.iter().enumerate() {
            let wt = self.t(&format!("conv{}.weight", i + 1));
            let b = self.t(&format!("conv{}.bias", i + 1));
            x = conv2d_direct(&x, ch, h, w, &wt.data, &b.data, spec.out_channels);
            ch = spec.out_channels;
            for v in &mut x {
                *v = v.max(0.0);
            }
            let (ph, pw) = spec.pool.window();
            if spec.pool != Pool::None {
                x = max_pool(&x, ch, h, w, ph, pw);
                h /= ph;
                w /= pw;
            }
        }
        // flatten C, H, W + normalised side
        let mut v = x;
        for (i, &s) in side[..c.side_inputs].iter().enumerate() {
            let (lo, hi) = (n.side_min[i] as f64, n.side_max[i] as f64);
            v.push(if hi > lo { (s as f64 - lo) / (hi - lo) } else { 0.0 });
        }
        let nd = c.dense_hidden.len() + 1;
        for j in 0..nd {
            let wt = self.t(&format!("fc{}.weight", j + 1));
            let b = self.t(&format!("fc{}.bias", j + 1));
            let (dout, din) = (wt.shape[0], wt.shape[1]);
            let mut y = vec![0.0; dout];
            for o in 0..dout {
                let mut acc = b.data[o];
                for k in 0..din {
                    acc += wt.data[o * din + k] * v[k];
                }
                y[o] = if j + 1 < nd {
                    acc.max(0.0)
                } else if c.output_activation == OutputActivation::Tanh {
                    acc.tanh()
                } else {
                    acc
                };
            }
            v = y;
        }
        v.iter()
            .enumerate()
            .map(|(i, &y)| {
                let (lo, hi) = (n.output_min[i] as f64, n.output_max[i] as f64);
                lo + (y + 1.0) * 0.5 * (hi - lo)
            })
            .collect()
    }
}

/// Direct 3x3 convolution, same padding, stride 1, NCHW single sample:
/// `y[o][i][j] = b[o] + sum_{c,kh,kw} w[o][c][kh][kw] * x[c][i+kh-1][j+kw-1]`.
pub fn conv2d_direct(
    x: &[f64],
    cin: usize,
    h: usize,
    w: usize,
    wt: &[f64],
    b: &[f64],
    cout: usize,
) -> Vec<f64> {
    let mut y = vec![0.0; cout * h * w];
    for o in 0..cout {
        for i in 0..h {
            for j in 0..w {
                let mut acc = b[o];
                for c in 0..cin {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            let (si, sj) =
                                (i as isize + kh as isize - 1, j as isize + kw as isize - 1);
                            if si < 0 || sj < 0 || si >= h as isize || sj >= w as isize {
                                continue;
                            }
                            acc += wt[((o * cin + c) * 3 + kh) * 3 + kw]
                                * x[(c * h + si as usize) * w + sj as usize];
                        }
                    }
                }
                y[(o * h + i) * w + j] = acc;
            }
        }
    }
    y
}

/// Max pooling with kernel = stride = (ph, pw), floor, NCHW single sample.
pub fn max_pool(x: &[f64], c: usize, h: usize, w: usize, ph: usize, pw: usize) -> Vec<f64> {
    let (ho, wo) = (h / ph, w / pw);
    let mut y = vec![0.0; c * ho * wo];
    for ch in 0..c {
        for i in 0..ho {
            for j in 0..wo {
                let mut m = f64::NEG_INFINITY;
                for a in 0..ph {
                    for bb in 0..pw {
                        m = m.max(x[(ch * h + i * ph + a) * w + j * pw + bb]);
                    }
                }
                y[(ch * ho + i) * wo + j] = m;
            }
        }
    }
    y
}

/// Input gradient of [`conv2d_direct`] (same padding, NCHW single sample): from the output
/// gradient `dy` (`[cout][h][w]`), `dx[c][i][j] = sum_{o,kh,kw} w[o][c][kh][kw] *
/// dy[o][i-kh+1][j-kw+1]` (zero outside the image).
pub fn conv2d_input_grad(
    dy: &[f64],
    cout: usize,
    h: usize,
    w: usize,
    wt: &[f64],
    cin: usize,
) -> Vec<f64> {
    let mut dx = vec![0.0; cin * h * w];
    for c in 0..cin {
        for i in 0..h {
            for j in 0..w {
                let mut acc = 0.0;
                for o in 0..cout {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            let (si, sj) =
                                (i as isize - kh as isize + 1, j as isize - kw as isize + 1);
                            if si < 0 || sj < 0 || si >= h as isize || sj >= w as isize {
                                continue;
                            }
                            acc += wt[((o * cin + c) * 3 + kh) * 3 + kw]
                                * dy[(o * h + si as usize) * w + sj as usize];
                        }
                    }
                }
                dx[(c * h + i) * w + j] = acc;
            }
        }
    }
    dx
}

/// Weight gradient of [`conv2d_direct`] (PyTorch layout `[cout][cin][3][3]`): from the input
/// `x` (`[cin][h][w]`) and the output gradient `dy` (`[cout][h][w]`),
/// `dw[o][c][kh][kw] = sum_{i,j} dy[o][i][j] * x[c][i+kh-1][j+kw-1]`.
pub fn conv2d_weight_grad(
    x: &[f64],
    cin: usize,
    h: usize,
    w: usize,
    dy: &[f64],
    cout: usize,
) -> Vec<f64> {
    let mut dw = vec![0.0; cout * cin * 9];
    for o in 0..cout {
        for c in 0..cin {
            for kh in 0..3 {
                for kw in 0..3 {
                    let mut acc = 0.0;
                    for i in 0..h {
                        for j in 0..w {
                            let (si, sj) =
                                (i as isize + kh as isize - 1, j as isize + kw as isize - 1);
                            if si < 0 || sj < 0 || si >= h as isize || sj >= w as isize {
                                continue;
                            }
                            acc += dy[(o * h + i) * w + j]
                                * x[(c * h + si as usize) * w + sj as usize];
                        }
                    }
                    dw[((o * cin + c) * 3 + kh) * 3 + kw] = acc;
                }
            }
        }
    }
    dw
}
