//! uvtrack: dense correspondence for 3D facial capture.
//!
//! The pipeline, top to bottom: [`image`] (planar f32 images) → [`flow`] (optical flow with
//! the Laplacian mesh energy) → [`mesh`] and [`uv`] (textured scans and UV-space geometry)
//! → registration → [`model`] (morphable models of the registered meshes) and [`export`]
//! (sequences as animated glTF or NumPy arrays). The CLI in `main.rs` is a thin layer over these modules.

// Stencil and pixel loops index several planes with one pixel index; iterator chains there
// read worse than the index.
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod export;
pub mod flow;
pub mod fsutil;
pub mod geom;
pub mod image;
pub mod mesh;
pub mod model;
pub mod register;
pub mod uv;

pub use error::{Error, Result};
