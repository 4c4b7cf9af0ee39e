//! `GET /authoritymap`: the force-authority map over the camera view (issue 14 item 5), for the
//! page's overlay. The map depends only on the rig (coils, bead, water, current limit), never
//! on the scene, so it is computed once, on the blocking pool, when first asked for, and every
//! client then gets the same map; clients asking while it is computed wait for that one.

use std::sync::Arc;

use tokio::sync::OnceCell;

use super::error::ApiError;
use crate::authority::{AuthorityMap, CpuAuthority};
use crate::config::Config;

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
                let model = crate::physics::ForceModel::new(field, &config.particle, &config.water);
                let limit = config.coils.max_current_a;
                tokio::task::spawn_blocking(move || {
                    AuthorityMap::over_camera_view(&model, &config.camera, limit, &CpuAuthority)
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
