//! Dense two-frame optical flow: `I1(x) ≈ I2(x + w(x))`.
//!
//! Methods: `laplacian` (Brox data term, robust smoothness and the Laplacian cotangent mesh
//! term of Li, Cosker and Brown), `brox` (the same without the mesh term), `hs`
//! (Horn-Schunck, coarse to fine with warping) and `lk` (pyramidal iterative Lucas-Kanade).

pub mod field;
pub mod laplacian;
pub mod variational;

pub use field::{flow_error, Flow, FlowError};
pub use variational::{Penalty, Reference, VariationalParams};
