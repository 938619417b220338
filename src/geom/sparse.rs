//! Sparse symmetric positive definite systems with a fixed sparsity pattern: the pattern
//! and its symbolic Cholesky factorisation (faer, AMD ordering) are made once; each solve
//! fills the values, factorises numerically and solves for several right-hand sides.

#![allow(dead_code)] // snapshot of the geometry branch, replaced on merge

use crate::error::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky,
    SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};

/// The lower triangle of a symmetric `n × n` pattern in compressed columns (row indices
/// sorted within each column, the diagonal always present).
#[derive(Clone, Debug)]
pub(crate) struct Pattern {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
}

impl Pattern {
    /// The pattern holding the diagonal and every `(i, j)` of `entries` (either order;
    /// duplicates are merged).
    pub fn new(n: usize, entries: impl IntoIterator<Item = (usize, usize)>) -> Pattern {
        let mut e: Vec<(usize, usize)> = (0..n).map(|i| (i, i)).collect();
        // (column, row) with row ≥ column
        e.extend(
            entries
                .into_iter()
                .filter(|&(i, j)| i < n && j < n)
                .map(|(i, j)| (i.min(j), i.max(j))),
        );
        e.sort_unstable();
        e.dedup();
        let mut col_ptr = vec![0usize; n + 1];
        for &(c, _) in &e {
            col_ptr[c + 1] += 1;
        }
        for c in 0..n {
            col_ptr[c + 1] += col_ptr[c];
        }
        let row_idx = e.into_iter().map(|(_, r)| r).collect();
        Pattern {
            n,
            col_ptr,
            row_idx,
        }
    }

    /// The position of entry `(i, j)` (either order) in the value array.
    #[inline]
    pub fn index(&self, i: usize, j: usize) -> Option<usize> {
        let (c, r) = (i.min(j), i.max(j));
        let lo = self.col_ptr[c];
        let rows = &self.row_idx[lo..self.col_ptr[c + 1]];
        rows.binary_search(&r).ok().map(|k| lo + k)
    }

    /// Number of stored entries (lower triangle).
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    pub fn n(&self) -> usize {
        self.n
    }

    /// The columns and rows of the stored entries, in value order.
    pub fn entries(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.n).flat_map(move |c| {
            self.row_idx[self.col_ptr[c]..self.col_ptr[c + 1]]
                .iter()
                .map(move |&r| (c, r))
        })
    }
}

/// A reusable sparse Cholesky solver for one pattern.
pub(crate) struct SpdSolver {
    pattern: Pattern,
    symbolic: SymbolicCholesky<usize>,
    factor: Vec<f64>,
    mem: MemBuffer,
    factored: bool,
}

impl SpdSolver {
    /// The symbolic factorisation of `pattern`, with workspace for `rhs` right-hand sides.
    pub fn new(pattern: Pattern, rhs: usize) -> Result<SpdSolver> {
        let n = pattern.n;
        let sym =
            SymbolicSparseColMatRef::new_checked(n, n, &pattern.col_ptr, None, &pattern.row_idx);
        let symbolic = factorize_symbolic_cholesky(
            sym,
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| Error::invalid(format!("sparse Cholesky (symbolic): {e:?}")))?;
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(rhs.max(1), Par::Seq),
        ]);
        let mem = MemBuffer::try_new(req)
            .map_err(|_| Error::invalid("sparse Cholesky: out of memory"))?;
        let factor = vec![0.0; symbolic.len_val()];
        Ok(SpdSolver {
            pattern,
            symbolic,
            factor,
            mem,
            factored: false,
        })
    }

    pub fn pattern(&self) -> &Pattern {
        &self.pattern
    }

    /// Entries of the factor `L` (its fill, a measure of the solve's cost).
    pub fn factor_len(&self) -> usize {
        self.factor.len()
    }

    /// Factorises the matrix whose lower-triangle values (in the pattern's order) are
    /// `values`. Errors when it is not numerically positive definite.
    pub fn factorize(&mut self, values: &[f64]) -> Result<()> {
        let p = &self.pattern;
        if values.len() != p.nnz() {
            return Err(Error::invalid("sparse Cholesky: wrong number of values"));
        }
        let sym = SymbolicSparseColMatRef::new_checked(p.n, p.n, &p.col_ptr, None, &p.row_idx);
        let a = SparseColMatRef::new(sym, values);
        self.factored = false;
        self.symbolic
            .factorize_numeric_llt(
                &mut self.factor,
                a,
                Side::Lower,
                LltRegularization::default(),
                Par::Seq,
                MemStack::new(&mut self.mem),
                Default::default(),
            )
            .map_err(|e| {
                Error::invalid(format!(
                    "sparse Cholesky: the system is not positive definite ({e})"
                ))
            })?;
        self.factored = true;
        Ok(())
    }

    /// Solves in place for the columns of `rhs` (column-major, `n × k`), with the last
    /// factorisation.
    pub fn solve(&mut self, rhs: &mut [f64], k: usize) -> Result<()> {
        let n = self.pattern.n;
        if !self.factored || rhs.len() != n * k {
            return Err(Error::invalid("sparse Cholesky: solve without a factor"));
        }
        let x = MatMut::from_column_major_slice_mut(rhs, n, k);
        LltRef::new(&self.symbolic, &self.factor).solve_in_place_with_conj(
            Conj::No,
            x,
            Par::Seq,
            MemStack::new(&mut self.mem),
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_tridiagonal_system() {
        // A = tridiag(-1, 2.5, -1), x known
        let n = 50;
        let p = Pattern::new(n, (1..n).map(|i| (i, i - 1)));
        let mut vals = vec![0.0; p.nnz()];
        for i in 0..n {
            vals[p.index(i, i).unwrap()] = 2.5;
            if i > 0 {
                vals[p.index(i - 1, i).unwrap()] = -1.0;
            }
        }
        let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).sin()).collect();
        let mut b = vec![0.0; 2 * n];
        for i in 0..n {
            b[i] = 2.5 * x[i] - if i > 0 { x[i - 1] } else { 0.0 } - x.get(i + 1).unwrap_or(&0.0);
            b[n + i] = 2.0 * b[i];
        }
        let mut s = SpdSolver::new(p, 2).unwrap();
        s.factorize(&vals).unwrap();
        s.solve(&mut b, 2).unwrap();
        for i in 0..n {
            assert!((b[i] - x[i]).abs() < 1e-12);
            assert!((b[n + i] - 2.0 * x[i]).abs() < 1e-12);
        }
        // an indefinite matrix is an error, not a panic
        let mut bad = vals.clone();
        bad[0] = -5.0;
        assert!(s.factorize(&bad).is_err());
        assert!(s.solve(&mut b, 2).is_err());
    }
}
