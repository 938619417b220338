//! The reference prepared once for a whole run: loaded, its registration space made and
//! baked ([`super::proxy::PreparedSpace`]), the flow's reference prepared in that space,
//! and the geometric figures that every scan needs (its size, its stretch in the space).

use super::proxy::{diagonal, PreparedSpace};
use super::{load_textured_with_limits, PreparedReference, RegisterConfig};
use crate::error::Result;
use crate::mesh::Scan;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The reference of a run.
pub struct Registration {
    /// The reference's file.
    pub path: PathBuf,
    /// The reference as loaded: its own faces and UVs are those of every output. Its
    /// texture is let go once the space is made (the flow works from the space's map; the
    /// texture's size is kept in `texture_size`): at 4096² it is 200 MB held for the whole
    /// sequence.
    pub reference: Scan,
    /// The reference texture's width and height (the output textures' size by default).
    pub texture_size: Option<(usize, usize)>,
    /// Its registration space; `space.reference` is the flow's reference there (in the
    /// reference's own layout when the space is [`super::space::SpaceKind::Own`]).
    pub space: PreparedSpace,
    /// Per vertex of the space's mesh: its stretch relative to the median
    /// ([`PreparedSpace::stretch`]).
    pub stretch: Vec<f64>,
    /// The reference's bounding-box diagonal.
    pub diagonal: f64,
    pub config: RegisterConfig,
    /// Time spent preparing.
    pub seconds: f64,
}

impl Registration {
    /// Loads and prepares the reference at `path`.
    pub fn new(path: &Path, config: &RegisterConfig) -> Result<Self> {
        let t = Instant::now();
        let reference =
            load_textured_with_limits(path, config.max_texture_pixels, config.max_vertices)?;
        Self::from_scan(reference, path, config, t)
    }

    /// Prepares an already loaded reference (`t`: when the preparation started).
    pub fn from_scan(
        mut reference: Scan,
        path: &Path,
        config: &RegisterConfig,
        t: Instant,
    ) -> Result<Self> {
        // the made (cylindrical) space unless the flow is to run between the scans' own
        // layouts, which needs the reference's own
        let kind = config
            .space_layout
            .unwrap_or(if config.uv_space == super::UvSpace::Scan {
                super::space::SpaceKind::Own
            } else {
                super::space::SpaceKind::Cylindrical
            });
        let space = PreparedSpace::new(&reference, path, config, Some(kind))?;
        let texture_size = reference.texture().map(|t| (t.width, t.height));
        drop(reference.take_texture());
        let stretch = space.stretch();
        let diagonal = diagonal(reference.positions());
        Ok(Registration {
            path: path.to_path_buf(),
            reference,
            texture_size,
            space,
            stretch,
            diagonal,
            config: config.clone(),
            seconds: t.elapsed().as_secs_f64(),
        })
    }

    /// The flow's reference (in the registration space).
    pub fn prepared(&self) -> &PreparedReference {
        &self.space.reference
    }

    /// A scan in the reference topology: the reference's own faces and UVs, `positions`,
    /// and a texture in the reference's own layout (or none: a shape whose texture is
    /// written elsewhere, as the temporally smoothed meshes' is).
    pub fn registered_mesh(
        &self,
        positions: Vec<[f32; 3]>,
        texture: Option<crate::image::Image>,
    ) -> Result<Scan> {
        let r = &self.reference;
        // a UDIM reference's outputs are written as a tile set again (a tile grid describes
        // a packed texture, so a shape without one has none)
        let tiles = texture.as_ref().and(r.tile_grid().cloned());
        Scan::new(crate::mesh::ScanParts {
            positions,
            tris: r.tris().to_vec(),
            uvs: r.uvs().to_vec(),
            uv_tris: r.uv_tris().to_vec(),
            texture,
            source: Some(self.path.clone()),
            tiles,
            ..Default::default()
        })
    }

    /// Whether the flow's reference is the reference in its own layout (so that the flow
    /// may also run between the scans' own UV maps and the reference's).
    pub fn own_layout(&self) -> bool {
        self.space.space.kind == super::space::SpaceKind::Own
    }
}
