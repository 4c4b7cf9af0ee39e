//! `GET /authoritymap`: the force-authority map over the camera view (issue 14 item 5), for the
//! page's overlay. The map depends only on the rig (coils, bead, water, current limit), never
//! on the scene, so it is computed once, on the blocking pool, when first asked for, and every
//! client then gets the same map; clients asking while it is computed wait for that one.

use std::sync::Arc;

use tokio::sync::OnceCell;

use super::error::ApiError;
use crate::authority::{AuthorityMap, CpuAuthority, DEFAULT_DIRECTIONS};
use crate::config::Config;
use crate::planning::{GridBounds, GridSpec};

/// Cells across and down the camera view: 32 x 24 cells of about 75 um, finer than the
/// authority varies (PHYSICS.md: grad B^2 changes by 46 % over the whole view).
pub const GRID_CELLS: (u32, u32) = (32, 24);

#[derive(Default)]
pub struct AuthorityMapCache {
    map: OnceCell<Arc<AuthorityMap>>,
}

impl AuthorityMapCache {
    /// The map (72 directions), computed on first use on the CPU path (the reference; lavapipe,
    /// the wgpu adapter here, is slower on this size).
    pub async fn get(
        &self,
        config: &Arc<Config>,
        field: &Arc<dyn crate::physics::FieldModel>,
    ) -> Result<Arc<AuthorityMap>, ApiError> {
        let (config, field) = (config.clone(), field.clone());
        self.map
            .get_or_try_init(|| async move {
                let grid = GridSpec::new(
                    GridBounds::camera_view(&config.camera),
                    GRID_CELLS.0,
                    GRID_CELLS.1,
                )
                .map_err(|e| ApiError::internal(e.to_string()))?;
                let model = crate::physics::ForceModel::new(field, &config.particle, &config.water);
                let limit = config.coils.max_current_a;
                tokio::task::spawn_blocking(move || {
                    AuthorityMap::compute(&model, grid, limit, DEFAULT_DIRECTIONS, &CpuAuthority)
                })
                .await
                .map_err(|e| ApiError::internal(e.to_string()))?
                .map(Arc::new)
                .map_err(|e| ApiError::internal(e.to_string()))
            })
            .await
            .cloned()
    }
}
