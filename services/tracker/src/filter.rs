//! The constant-velocity Kalman filter of one track (f64, nalgebra fixed-size matrices, no
//! allocation).
//!
//! State `s = [x, y, vx, vy]` (world frame), measurement `z = H s + w` with `H = [I2 0]` and
//! `w ~ N(0, R)` (`R` from the cluster, see [`crate::segment`]).
//!
//! ```text
//! F(dt) = | I  dt*I |      Q(dt) = q | dt^3/3*I  dt^2/2*I |     q: acceleration PSD, m^2/s^3
//!         | 0   I   |                | dt^2/2*I  dt*I     |
//! ```
//! Prediction `s = F s`, `P = F P F' + Q`; update with `S = H P H' + R`, `K = P H' S^-1`,
//! `s += K (z - H s)` and the Joseph form `P = (I - K H) P (I - K H)' + K R K'`, symmetrised,
//! which stays positive definite in floating point.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};

/// A constant-velocity track state and its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CvFilter {
    /// `[x, y, vx, vy]`.
    pub state: Vector4<f64>,
    /// Covariance of `state`.
    pub covariance: Matrix4<f64>,
}

fn h() -> Matrix2x4<f64> {
    Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

impl CvFilter {
    /// A track at measurement `z` (covariance `r`) with zero velocity of standard deviation
    /// `velocity_sigma_mps` per axis.
    pub fn new(z: Vector2<f64>, r: &Matrix2<f64>, velocity_sigma_mps: f64) -> Self {
        let mut p = Matrix4::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        let v2 = velocity_sigma_mps * velocity_sigma_mps;
        p[(2, 2)] = v2;
        p[(3, 3)] = v2;
        CvFilter { state: Vector4::new(z[0], z[1], 0.0, 0.0), covariance: p }
    }

    /// Propagates by `dt_s` seconds with acceleration PSD `q`.
    pub fn predict(&mut self, dt_s: f64, q: f64) {
        if dt_s <= 0.0 {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt_s;
        f[(1, 3)] = dt_s;
        let (d1, d2, d3) = (q * dt_s, q * dt_s * dt_s / 2.0, q * dt_s.powi(3) / 3.0);
        #[rustfmt::skip]
        let qm = Matrix4::new(
            d3, 0.0, d2, 0.0,
            0.0, d3, 0.0, d2,
            d2, 0.0, d1, 0.0,
            0.0, d2, 0.0, d1,
        );
        self.state = f * self.state;
        self.covariance = f * self.covariance * f.transpose() + qm;
    }

    /// Innovation `z - H s` and its covariance `S = H P H' + R`.
    pub fn innovation(&self, z: Vector2<f64>, r: &Matrix2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let nu = z - self.state.fixed_rows::<2>(0);
        let s = self.covariance.fixed_view::<2, 2>(0, 0) + r;
        (nu, s)
    }

    /// Squared Mahalanobis distance of `z`; `None` if `S` is not invertible.
    pub fn mahalanobis2(&self, z: Vector2<f64>, r: &Matrix2<f64>) -> Option<f64> {
        let (nu, s) = self.innovation(z, r);
        let d2 = (nu.transpose() * s.try_inverse()? * nu)[(0, 0)];
        d2.is_finite().then_some(d2)
    }

    /// Measurement update; returns false (state unchanged) if `S` is not invertible or the
    /// result would not be finite.
    pub fn update(&mut self, z: Vector2<f64>, r: &Matrix2<f64>) -> bool {
        let (nu, s) = self.innovation(z, r);
        let Some(s_inv) = s.try_inverse() else { return false };
        let ht: Matrix4x2<f64> = h().transpose();
        let k = self.covariance * ht * s_inv;
        let ikh = Matrix4::identity() - k * h();
        let p = ikh * self.covariance * ikh.transpose() + k * r * k.transpose();
        let p = (p + p.transpose()) * 0.5;
        let x = self.state + k * nu;
        if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
            return false;
        }
        self.state = x;
        self.covariance = p;
        true
    }

    /// Moves the position to measurement `z` with covariance `r`, keeping the velocity and its
    /// covariance (the cross-covariance is dropped): the reference point jumped on the body.
    pub fn reanchor(&mut self, z: Vector2<f64>, r: &Matrix2<f64>) {
        self.state[0] = z[0];
        self.state[1] = z[1];
        let pvv = self.covariance.fixed_view::<2, 2>(2, 2).into_owned();
        let mut p = Matrix4::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        p.fixed_view_mut::<2, 2>(2, 2).copy_from(&pvv);
        self.covariance = p;
    }

    /// Whether state and covariance are finite.
    pub fn is_finite(&self) -> bool {
        self.state.iter().chain(self.covariance.iter()).all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_velocity_is_recovered_from_exact_positions() {
        let r = Matrix2::identity() * 0.25;
        let mut f = CvFilter::new(Vector2::new(0.0, 0.0), &r, 5.0);
        for k in 1..=20 {
            f.predict(1.0, 0.02);
            let t = k as f64;
            assert!(f.update(Vector2::new(1.0 * t, -3.0 * t), &r));
        }
        assert!((f.state[2] - 1.0).abs() < 0.05 && (f.state[3] + 3.0).abs() < 0.05, "{f:?}");
        let p = f.covariance;
        assert!((p - p.transpose()).abs().max() < 1e-12);
        assert!(p.symmetric_eigenvalues().iter().all(|&e| e > 0.0));
    }

    #[test]
    fn prediction_grows_the_covariance_by_q() {
        let r = Matrix2::identity();
        let mut f = CvFilter::new(Vector2::new(0.0, 0.0), &r, 0.0);
        f.predict(2.0, 0.5);
        // Zero initial velocity variance: P_vv = q dt, P_xx = 1 + q dt^3 / 3.
        assert!((f.covariance[(2, 2)] - 1.0).abs() < 1e-12);
        assert!((f.covariance[(0, 0)] - (1.0 + 0.5 * 8.0 / 3.0)).abs() < 1e-12);
        assert!((f.covariance[(0, 2)] - 0.5 * 2.0).abs() < 1e-12);
    }
}
