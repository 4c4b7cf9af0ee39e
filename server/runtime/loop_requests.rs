//! A client's request applied on the loop's own state ([`super::requests`]), answered with the
//! reply and the resource written with its new revision. The read-modify-write steps happen here,
//! where the state is owned: a controller patch is merged into the controller in use, a preset is
//! centred and fitted into the view with the calibration in use, and the waypoint cap is checked
//! where edits are applied one at a time.

use nalgebra::Vector2;

use super::commands::{CommandError, ListEdit};
use super::loop_core::LoopCore;
use super::requests::{
    merge, Answer, CalibratingReply, ClicksBody, ClicksReply, ControllerPatch, IdentifyBody,
    IdentifyWhat, IdentifyingReply, LoopReply, ModeBody, PresetBody, PresetReply, Request,
    ResetReply, SelectBody, Written,
};
use super::telemetry::Resource;
use super::timing::TickClock;
use crate::config::ControlConfig;
use crate::control::path::presets;
use crate::planning::Obstacle;

impl LoopCore {
    /// Apply a client's request on the loop's own state: its answer, and the resource it wrote
    /// with that resource's new revision (the API answers once telemetry carries it).
    pub fn request(
        &mut self,
        request: Request,
        clock: &dyn TickClock,
    ) -> Result<Answer, CommandError> {
        // Any request but the identification's own ends a timing identification under way:
        // nothing drives open loop past a stop, a mode, a calibration or a scene edit.
        if !matches!(request, Request::Identify(_)) {
            self.cancel_timing(request.name());
        }
        let waypoint = |x_um: f64, y_um: f64| Vector2::new(x_um, y_um);
        Ok(match request {
            Request::SetTarget(p) => {
                Answer::revised(Resource::Target, self.set_target(Some(p.vector()))?)
            }
            Request::ClearTarget => Answer::revised(Resource::Target, self.set_target(None)?),
            Request::SetWaypoints(body) => {
                let points = body.waypoints.iter().map(|p| p.vector()).collect();
                let r = self.edit_waypoints(ListEdit::Replace(points), Some(body.closed))?;
                Answer::revised(Resource::Waypoints, r)
            }
            Request::AddWaypoint(b) => {
                let edit = ListEdit::Insert {
                    index: b.index,
                    item: waypoint(b.x_um, b.y_um),
                };
                Answer::revised(Resource::Waypoints, self.edit_waypoints(edit, None)?)
            }
            Request::MoveWaypoint { index, x_um, y_um } => {
                let edit = ListEdit::Update {
                    index,
                    item: waypoint(x_um, y_um),
                };
                Answer::revised(Resource::Waypoints, self.edit_waypoints(edit, None)?)
            }
            Request::DeleteWaypoint { index } => {
                let r = self.edit_waypoints(ListEdit::Delete { index }, None)?;
                Answer::revised(Resource::Waypoints, r)
            }
            Request::ClearWaypoints => Answer::revised(
                Resource::Waypoints,
                self.edit_waypoints(ListEdit::Clear, None)?,
            ),
            Request::WaypointPreset(body) => {
                let preset = self.waypoint_preset(body)?;
                Answer {
                    written: Some(Written {
                        resource: Resource::Waypoints,
                        revision: preset.revision,
                    }),
                    reply: LoopReply::Preset(preset),
                }
            }
            Request::SetObstacles(body) => {
                let r = self.edit_obstacles(ListEdit::Replace(body.obstacles))?;
                Answer::revised(Resource::Obstacles, r)
            }
            Request::AddObstacle(item) => {
                let r = self.edit_obstacles(ListEdit::Insert { index: None, item })?;
                Answer::revised(Resource::Obstacles, r)
            }
            Request::MoveObstacle { index, obstacle } => {
                let r = self.edit_obstacles(ListEdit::Update {
                    index,
                    item: obstacle,
                })?;
                Answer::revised(Resource::Obstacles, r)
            }
            Request::DeleteObstacle { index } => Answer::revised(
                Resource::Obstacles,
                self.edit_obstacles(ListEdit::Delete { index })?,
            ),
            Request::ClearObstacles => {
                Answer::revised(Resource::Obstacles, self.edit_obstacles(ListEdit::Clear)?)
            }
            Request::Plan(body) => {
                let objective = body.objective.unwrap_or(self.config.planning.objective);
                let preview = self.plan(body.planner, objective, clock)?;
                Answer {
                    written: Some(Written {
                        resource: Resource::Waypoints,
                        revision: preview.waypoints_revision,
                    }),
                    reply: LoopReply::Plan(preview),
                }
            }
            Request::SetController(ControllerPatch(patch)) => {
                Answer::revised(Resource::Controller, self.patch_control(patch)?)
            }
            Request::SetMode(ModeBody { mode }) => {
                Answer::revised(Resource::Mode, self.set_mode(mode)?)
            }
            Request::Go => Answer::revised(Resource::Mode, self.go()?),
            Request::Hold => Answer::revised(Resource::Mode, self.hold_here()?),
            Request::Jog(body) => {
                let answer = self.jog(Vector2::new(body.vx_um_s, body.vy_um_s))?;
                Answer {
                    written: Some(Written {
                        resource: Resource::Mode,
                        revision: answer.revision,
                    }),
                    reply: LoopReply::Jog(answer),
                }
            }
            Request::SelectParticle(SelectBody { id }) => {
                Answer::revised(Resource::Particles, self.select_particle(id)?)
            }
            Request::Reset => {
                self.reset();
                Answer::reply(LoopReply::Reset(ResetReply { reset: true }))
            }
            Request::CalibrationStart => {
                self.start_calibration()?;
                Answer::reply(LoopReply::Calibrating(CalibratingReply {
                    calibrating: true,
                }))
            }
            Request::CalibrationClicks(ClicksBody {
                centre_px,
                right_px,
            }) => {
                for (field, p) in [("centre_px", centre_px), ("right_px", right_px)] {
                    for (axis, v) in [("x_px", p.x_px), ("y_px", p.y_px)] {
                        if !v.is_finite() {
                            return Err(CommandError::invalid(
                                format!("{field}.{axis}"),
                                format!("{v} is not a finite number"),
                            ));
                        }
                    }
                }
                let result = self.submit_calibration(
                    Vector2::new(centre_px.x_px, centre_px.y_px),
                    Vector2::new(right_px.x_px, right_px.y_px),
                )?;
                Answer::reply(LoopReply::Clicks(ClicksReply {
                    transform: result.transform,
                    rotation_deg: result.transform.rotation_rad.to_degrees(),
                    centre_dot_px: result.centre_dot_px,
                    right_dot_px: result.right_dot_px,
                    dots_used: result.dots_used,
                    residual_rms_px: result.residual_rms_px,
                }))
            }
            Request::CalibrationCancel => {
                self.end_calibration();
                Answer::reply(LoopReply::Calibrating(CalibratingReply {
                    calibrating: false,
                }))
            }
            Request::Identify(IdentifyBody { what }) => match what {
                IdentifyWhat::Timing => {
                    self.start_timing_identification()?;
                    Answer::reply(LoopReply::Identifying(IdentifyingReply {
                        what,
                        duration_s: self.config.identification.timing_duration_s,
                    }))
                }
            },
        })
    }

    /// Edit the waypoints (in order, one edit at a time), within `server.max_waypoints`.
    fn edit_waypoints(
        &mut self,
        edit: ListEdit<Vector2<f64>>,
        closed: Option<bool>,
    ) -> Result<u64, CommandError> {
        let max = self.config.server.max_waypoints;
        let adds_one = matches!(edit, ListEdit::Insert { .. });
        let list = edit.applied(&self.scene.waypoints.waypoints_um, "waypoints")?;
        // The one check of the cap, here where edits are applied one at a time: concurrent
        // additions cannot pass it together. A list given whole that is too long is an invalid
        // value (the document states the cap); one more on a full list depends on the list: a
        // conflict.
        if list.len() > max {
            let message = format!(
                "{} waypoints, at most {max} (server.max_waypoints)",
                list.len()
            );
            return Err(if adds_one {
                CommandError::conflict(format!("the list is full: {message}"))
            } else {
                CommandError::invalid("waypoints", message)
            });
        }
        self.set_waypoints(list, closed.unwrap_or(self.scene.waypoints.closed))
    }

    /// Edit the obstacles, within `planning.max_obstacles`.
    fn edit_obstacles(&mut self, edit: ListEdit<Obstacle>) -> Result<u64, CommandError> {
        let max = self.path_planner.limits().max_count;
        let adds_one = matches!(edit, ListEdit::Insert { .. });
        let list = edit.applied(&self.scene.obstacles, "obstacles")?;
        // One more on a full list: a conflict (as for the waypoints); a whole list too long is
        // the invalid value `set_obstacles` names.
        if adds_one && list.len() > max {
            return Err(CommandError::conflict(format!(
                "the list is full: {} obstacles, at most {max} (planning.max_obstacles)",
                list.len()
            )));
        }
        self.set_obstacles(list)
    }

    /// Replace the waypoints with a preset shape, closed, centred on the body's centre (else the
    /// target, else the bead, else the middle of the view) and moved so that all of it is in
    /// the camera's view ([`presets::fit_in_view`], with the calibration in use).
    pub fn waypoint_preset(&mut self, body: PresetBody) -> Result<PresetReply, CommandError> {
        let width_um = self.config.rig.reservoir_width_um;
        if !presets::size_range_um(width_um).contains(body.size_um) {
            return Err(CommandError::invalid(
                "size_um",
                format!(
                    "must be positive and at most the reservoir's width of {width_um} um, got {}",
                    body.size_um
                ),
            ));
        }
        let transform = self.calibration.transform;
        let view_px = Vector2::new(
            self.config.camera.width_px as f64,
            self.config.camera.height_px as f64,
        );
        let centre = match body.centre_um {
            Some(c) => {
                crate::geometry::check_in_reservoir("centre_um", c[0], c[1], width_um)
                    .map_err(|e| CommandError::invalid("centre_um", e.to_string()))?;
                Vector2::new(c[0], c[1])
            }
            None => self
                .scene
                .target_um
                .or(self.tracking.estimator.estimate().map(|e| e.position_um))
                .unwrap_or_else(|| transform.px_to_rig(0.5 * view_px)),
        };
        let shape = body.name.path(centre, body.size_um).waypoints_um;
        let moved =
            presets::fit_in_view(&shape, centre, &transform, view_px, presets::VIEW_MARGIN_PX);
        let points: Vec<Vector2<f64>> = shape.iter().map(|p| p + moved).collect();
        // A valid size and centre may still not fit: the shape moved into the view can reach past
        // the reservoir's edge (a large shape where the view is off centre). That depends on the
        // calibration in use, not on the request's values: a conflict, not an invalid value.
        let axis = crate::geometry::reservoir_axis_um(width_um);
        if let Some(p) = points
            .iter()
            .find(|p| !(axis.contains(p.x) && axis.contains(p.y)))
        {
            return Err(CommandError::DoesNotFit {
                message: format!(
                    "the {:?} of {} um placed in the camera's view reaches ({:.0}, {:.0}) um, outside the reservoir (|x|, |y| <= {} um): choose a smaller size",
                    body.name,
                    body.size_um,
                    p.x,
                    p.y,
                    axis.max
                ),
            });
        }
        let count = points.len();
        let centre = centre + moved;
        let revision = self.edit_waypoints(ListEdit::Replace(points), Some(true))?;
        Ok(PresetReply {
            revision,
            count,
            centre_um: [centre.x, centre.y],
        })
    }

    /// Merge a patch (any subset of the controller resource) into the controller in use, and
    /// use the result: done here, on the loop's own configuration, so two patches of different
    /// fields sent at once both land.
    pub fn patch_control(&mut self, patch: serde_json::Value) -> Result<u64, CommandError> {
        if !patch.is_object() {
            return Err(CommandError::invalid(
                "controller",
                "expected a JSON object",
            ));
        }
        let mut current = serde_json::to_value(&self.config.control)
            .map_err(|e| CommandError::invalid("controller", e.to_string()))?;
        merge(&mut current, patch);
        let control: ControlConfig = serde_path_to_error::deserialize(current)
            .map_err(|e| CommandError::invalid(e.path().to_string(), e.inner().to_string()))?;
        self.set_control(control)
    }
}
