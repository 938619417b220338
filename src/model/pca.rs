//! Principal component analysis of a few long vectors by the Gram-matrix route.
//!
//! With `n` samples of dimension `d` (shapes: `d = 3V`; textures: three colours per covered
//! texel) and `n ≪ d`, the centred data `X` (`n × d`) gives the `n × n` Gram matrix
//! `G = X Xᵀ`, whose eigenpairs `(λₖ, uₖ)` give the principal directions
//! `cₖ = Xᵀ uₖ / √λₖ` (unit length, orthogonal) and the variances `λₖ / (n − 1)`: the same
//! as a thin SVD `X = U S Vᵀ` with `λₖ = sₖ²`. Memory is the data, one `n × n` matrix and the
//! kept components; `G` is built in parallel over blocks of dimensions, accumulated in f64.

use crate::error::{Error, Result};
use nalgebra::{DMatrix, SymmetricEigen};
use rayon::prelude::*;

/// Dimensions per block for the Gram and component products.
const BLOCK: usize = 2048;
/// Eigenvalues at or below this fraction of the largest are numerically zero (the centred
/// data has rank at most `n − 1`).
const RANK_TOLERANCE: f64 = 1e-10;

/// How many principal components to keep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Selection {
    /// The first `k` (at most the rank of the data).
    Count(usize),
    /// The fewest whose explained variance adds up to at least this fraction (0 < f ≤ 1).
    Variance(f64),
    /// All components with non-zero variance (at most `n − 1`).
    All,
}

impl Selection {
    /// A short description for reports: `"components 5"`, `"variance 0.98"`, `"all"`.
    pub fn describe(&self) -> String {
        match self {
            Selection::Count(k) => format!("components {k}"),
            Selection::Variance(f) => format!("variance {f}"),
            Selection::All => "all".into(),
        }
    }
}

/// A fitted PCA. Components are unit vectors, mutually orthogonal, sorted by decreasing
/// variance.
#[derive(Clone, Debug)]
pub struct Pca {
    /// Dimension of the samples.
    pub dim: usize,
    /// Number of samples it was fitted on.
    pub samples: usize,
    /// The sample mean.
    pub mean: Vec<f64>,
    /// The kept components, `components[k]` of length `dim`.
    pub components: Vec<Vec<f32>>,
    /// Variance along every non-zero mode (eigenvalue / (n − 1)), kept or not, decreasing.
    pub all_variances: Vec<f64>,
    /// Total variance: trace of the covariance (sum over all modes).
    pub total_variance: f64,
}

impl Pca {
    /// Fits a PCA to `rows` (all of one length, at least two, finite).
    ///
    /// ```
    /// use uvtrack::model::pca::{Pca, Selection};
    /// let rows = vec![vec![0.0f32, 0.0], vec![2.0, 0.0], vec![4.0, 0.1]];
    /// let p = Pca::fit(&rows, Selection::All).unwrap();
    /// assert!(p.components[0][0].abs() > 0.99); // the long axis is x
    /// assert!((p.explained_ratio().iter().sum::<f64>() - 1.0).abs() < 1e-9);
    /// ```
    pub fn fit<R: AsRef<[f32]> + Sync>(rows: &[R], selection: Selection) -> Result<Pca> {
        let n = rows.len();
        if n < 2 {
            return Err(Error::invalid(format!(
                "PCA needs at least 2 samples, got {n}"
            )));
        }
        let d = rows[0].as_ref().len();
        if d == 0 {
            return Err(Error::invalid("PCA of empty samples"));
        }
        if let Some(i) = rows.iter().position(|r| r.as_ref().len() != d) {
            return Err(Error::invalid(format!(
                "sample {i} has dimension {}, sample 0 has {d}",
                rows[i].as_ref().len()
            )));
        }
        if let Some(i) = rows
            .iter()
            .position(|r| r.as_ref().iter().any(|v| !v.is_finite()))
        {
            return Err(Error::invalid(format!("sample {i} has a non-finite value")));
        }
        if let Selection::Variance(f) = selection {
            if !(f > 0.0 && f <= 1.0) {
                return Err(Error::invalid(format!(
                    "variance fraction {f} must be in (0, 1]"
                )));
            }
        }
        let mut mean = vec![0.0f64; d];
        mean.par_chunks_mut(BLOCK).enumerate().for_each(|(b, m)| {
            let off = b * BLOCK;
            for r in rows {
                let r = &r.as_ref()[off..off + m.len()];
                for (a, &v) in m.iter_mut().zip(r) {
                    *a += v as f64;
                }
            }
            for a in m.iter_mut() {
                *a /= n as f64;
            }
        });
        // centred block: n × len, rows are samples
        let block = |off: usize, len: usize| -> DMatrix<f64> {
            DMatrix::from_fn(n, len, |i, j| {
                rows[i].as_ref()[off + j] as f64 - mean[off + j]
            })
        };
        let blocks: Vec<(usize, usize)> = (0..d)
            .step_by(BLOCK)
            .map(|o| (o, BLOCK.min(d - o)))
            .collect();
        let gram = blocks
            .par_iter()
            .map(|&(o, len)| {
                let b = block(o, len);
                &b * b.transpose()
            })
            .reduce(|| DMatrix::zeros(n, n), |a, b| a + b);
        let total = gram.trace();
        let eig = SymmetricEigen::new(gram);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let lmax = eig.eigenvalues[order[0]].max(0.0);
        let rank = order
            .iter()
            .take(n - 1)
            .take_while(|&&k| eig.eigenvalues[k] > RANK_TOLERANCE * lmax && lmax > 0.0)
            .count();
        let all_variances: Vec<f64> = order[..rank]
            .iter()
            .map(|&k| eig.eigenvalues[k] / (n - 1) as f64)
            .collect();
        let total_variance = total / (n - 1) as f64;
        let keep = match selection {
            Selection::Count(k) => k.min(rank),
            Selection::All => rank,
            Selection::Variance(f) => {
                let mut acc = 0.0;
                let mut k = 0;
                while k < rank {
                    acc += all_variances[k] / total_variance;
                    k += 1;
                    if acc >= f - 1e-12 {
                        break;
                    }
                }
                k
            }
        };
        // components: K × d = (U_K / √λ)ᵀ X
        let mut weights = DMatrix::<f64>::zeros(keep, n);
        for (k, &e) in order[..keep].iter().enumerate() {
            let s = eig.eigenvalues[e].sqrt();
            for i in 0..n {
                weights[(k, i)] = eig.eigenvectors[(i, e)] / s;
            }
        }
        let mut components = vec![vec![0.0f32; d]; keep];
        if keep > 0 {
            let parts: Vec<DMatrix<f64>> = blocks
                .par_iter()
                .map(|&(o, len)| &weights * block(o, len))
                .collect();
            for (&(o, len), p) in blocks.iter().zip(&parts) {
                for (k, c) in components.iter_mut().enumerate() {
                    for j in 0..len {
                        c[o + j] = p[(k, j)] as f32;
                    }
                }
            }
        }
        Ok(Pca {
            dim: d,
            samples: n,
            mean,
            components,
            all_variances,
            total_variance,
        })
    }

    /// Number of kept components.
    pub fn kept(&self) -> usize {
        self.components.len()
    }

    /// Variances of the kept components.
    pub fn variances(&self) -> &[f64] {
        &self.all_variances[..self.kept()]
    }

    /// Standard deviations of the kept components.
    pub fn stddev(&self) -> Vec<f64> {
        self.variances().iter().map(|v| v.sqrt()).collect()
    }

    /// Fraction of the total variance along every non-zero mode (kept or not); sums to 1.
    pub fn explained_ratio(&self) -> Vec<f64> {
        self.all_variances
            .iter()
            .map(|v| {
                if self.total_variance > 0.0 {
                    v / self.total_variance
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Coefficients of `x` along the first `k` kept components (`cₖ = compₖ · (x − mean)`,
    /// in data units; divide by [`Pca::stddev`] for standard deviations). The least-squares
    /// fit, since the components are orthonormal.
    pub fn project(&self, x: &[f32], k: usize) -> Result<Vec<f64>> {
        self.check_dim(x.len())?;
        Ok(self.components[..k.min(self.kept())]
            .par_iter()
            .map(|c| {
                c.iter()
                    .zip(x)
                    .zip(&self.mean)
                    .map(|((&c, &x), &m)| c as f64 * (x as f64 - m))
                    .sum()
            })
            .collect())
    }

    /// `mean + Σ coeffs[k] · compₖ` (coefficients in data units, as [`Pca::project`]).
    pub fn reconstruct(&self, coeffs: &[f64]) -> Result<Vec<f32>> {
        if coeffs.len() > self.kept() {
            return Err(Error::invalid(format!(
                "{} coefficients given, the model has {} components",
                coeffs.len(),
                self.kept()
            )));
        }
        let mut out = vec![0.0f32; self.dim];
        out.par_chunks_mut(BLOCK).enumerate().for_each(|(b, o)| {
            let off = b * BLOCK;
            for (j, v) in o.iter_mut().enumerate() {
                let mut acc = self.mean[off + j];
                for (c, &w) in self.components.iter().zip(coeffs) {
                    acc += w * c[off + j] as f64;
                }
                *v = acc as f32;
            }
        });
        Ok(out)
    }

    fn check_dim(&self, len: usize) -> Result<()> {
        if len != self.dim {
            return Err(Error::invalid(format!(
                "sample has dimension {len}, the model {}",
                self.dim
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_one_data_has_one_component() {
        let rows: Vec<Vec<f32>> = (0..5)
            .map(|i| vec![i as f32, 2.0 * i as f32, -(i as f32)])
            .collect();
        let p = Pca::fit(&rows, Selection::All).unwrap();
        assert_eq!(p.kept(), 1);
        let c = &p.components[0];
        let s = 6f32.sqrt();
        let expect = [1.0 / s, 2.0 / s, -1.0 / s];
        let sign = c[0].signum();
        for k in 0..3 {
            assert!((c[k] * sign - expect[k]).abs() < 1e-6);
        }
        // variance of i·(1,2,−1) for i = 0..4: var(i) = 2.5, |(1,2,−1)|² = 6
        assert!((p.all_variances[0] - 15.0).abs() < 1e-9);
        assert!((p.total_variance - 15.0).abs() < 1e-9);
    }

    #[test]
    fn selection_by_variance_and_count() {
        // axis-aligned variances 100, 10, 1 (distinct points ±a on each axis)
        let mut rows = Vec::new();
        for (k, a) in [10.0f32, 10f32.sqrt(), 1.0].iter().enumerate() {
            for s in [-1.0, 1.0] {
                let mut r = vec![0.0f32; 3];
                r[k] = s * a;
                rows.push(r);
            }
        }
        let p = Pca::fit(&rows, Selection::Variance(0.9)).unwrap();
        assert_eq!(p.kept(), 1, "{:?}", p.explained_ratio());
        let p = Pca::fit(&rows, Selection::Variance(0.95)).unwrap();
        assert_eq!(p.kept(), 2);
        let p = Pca::fit(&rows, Selection::Count(10)).unwrap();
        assert_eq!(p.kept(), 3);
        assert!(Pca::fit(&rows, Selection::Variance(1.5)).is_err());
        assert!(Pca::fit(&rows[..1], Selection::All).is_err());
    }
}
