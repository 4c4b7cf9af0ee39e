//! `microsteer plan`: a path around circular obstacles (A* on the camera view's grid, thesis
//! Part II section III), optionally timed over repeats. `--json` prints the
//! [`PlanReport`] that `POST /api/v1/plan` answers inside its preview, plus `median_ms`.

use std::path::{Path, PathBuf};

use microsteer::planning::{
    obstacle_limits, GridBounds, GridSpec, Heuristic, Objective, Obstacle, PathPlanner, Plan,
    PlanOptions, PlanReport, Smoothing, TimeModel,
};
use nalgebra::Vector2;

use super::{load_config, parse, usage};

#[derive(clap::Args)]
pub struct PlanArgs {
    /// JSON list of obstacles: [{"x_um", "y_um", "radius_um", "boundary_um"}, ...].
    #[arg(long)]
    obstacles: PathBuf,
    /// Start X,Y in the rig frame [um].
    #[arg(long, allow_hyphen_values = true, value_parser = parse::point_um)]
    from: [f64; 2],
    /// Goal X,Y in the rig frame [um].
    #[arg(long, allow_hyphen_values = true, value_parser = parse::point_um)]
    to: [f64; 2],
    /// Grid WxH in cells (default planning.grid_width_cells x planning.grid_height_cells).
    #[arg(long, value_parser = microsteer::planning::parse_cells)]
    grid: Option<(u32, u32)>,
    /// manhattan, chebyshev, euclidean or octile (default planning.heuristic).
    #[arg(long)]
    heuristic: Option<Heuristic>,
    /// none, los or any-angle (default planning.smoothing).
    #[arg(long)]
    smooth: Option<Smoothing>,
    /// distance or time (default planning.objective): time minimises the travel time at the
    /// speeds of the force-authority map (computed on the CPU over the camera view, 32 x 24 cells).
    #[arg(long)]
    objective: Option<Objective>,
    /// Plan N times (weight map and search) and report the median time as median_ms.
    #[arg(long)]
    repeat: Option<u32>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: PlanArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let file = args.obstacles.display();
    let text = std::fs::read_to_string(&args.obstacles)
        .map_err(|e| usage(format!("cannot read {file}: {e}")))?;
    let obstacles: Vec<Obstacle> = serde_json::from_str(&text).map_err(|e| {
        usage(format!(
            "{file}: {e} (expected a list of {{\"x_um\", \"y_um\", \"radius_um\", \"boundary_um\"}})"
        ))
    })?;
    let (w, h) = args.grid.unwrap_or((
        config.planning.grid_width_cells,
        config.planning.grid_height_cells,
    ));
    let grid = GridSpec::new(GridBounds::camera_view(&config.camera), w, h)
        .map_err(|e| usage(format!("--grid: {e}")))?;
    let max_weight = config.planning.max_weight.clamp(1, 255) as u8;
    let mut planner = PathPlanner::new(
        grid,
        max_weight,
        obstacle_limits(&config.planning, &config.rig),
    );
    let options = PlanOptions {
        heuristic: args.heuristic.unwrap_or(config.planning.heuristic),
        smoothing: args.smooth.unwrap_or(config.planning.smoothing),
        objective: args.objective.unwrap_or(config.planning.objective),
    };
    // Both objectives report predicted_time_s, so they can be compared.
    planner.set_time_model(Some(time_model(&config)?));
    let (from, to) = (Vector2::from(args.from), Vector2::from(args.to));
    let run_once = |planner: &mut PathPlanner| -> anyhow::Result<Plan> {
        planner
            .set_obstacles(&obstacles, 0.0)
            .map_err(|e| usage(format!("{file}: {e}")))?;
        planner
            .plan(from, to, options)
            .map_err(|e| usage(e.to_string()))
    };
    let result = run_once(&mut planner)?;
    let median_ms = match args.repeat {
        None => None,
        Some(0) => return Err(usage("--repeat must be at least 1")),
        Some(n) => {
            let mut times: Vec<f64> = Vec::with_capacity(n as usize);
            for _ in 0..n {
                let t0 = std::time::Instant::now();
                std::hint::black_box(run_once(&mut planner)?);
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            Some(times[times.len() / 2])
        }
    };
    let report = PlanReport::of_plan(&result, options, planner.grid());
    if args.json {
        // The API's report (`POST /api/v1/plan` answers the same keys inside its preview),
        // with the repeat's median.
        let mut out = serde_json::to_value(&report)?;
        if let Some(ms) = median_ms {
            out["median_ms"] = serde_json::json!(ms);
        }
        println!("{out}");
        return Ok(());
    }
    let path = &report.path_um;
    let points: Vec<String> = path
        .iter()
        .map(|p| format!("[{:.1}, {:.1}]", p[0], p[1]))
        .collect();
    println!("path_um        [{}]", points.join(", "));
    println!("cost           {}", result.cost);
    println!("objective      {}", options.objective);
    println!("length_um      {:.1}", result.length_um);
    if let Some(t) = result.predicted_time_s {
        println!("predicted_time_s {t:.3}");
    }
    println!("expanded       {}", result.expanded);
    println!(
        "grid           {w} x {h} cells, heuristic {}, smoothing {}{}",
        options.heuristic,
        options.smoothing,
        if result.start_moved {
            ", start moved out of an obstacle"
        } else {
            ""
        }
    );
    if let Some(ms) = median_ms {
        println!("median_ms      {ms:.4}");
    }
    Ok(())
}

/// The time objective's model: the force-authority map over the camera view as the server
/// uses it (`config::authority_map`) with the follower's cruise speed and margin.
fn time_model(config: &microsteer::config::Config) -> anyhow::Result<TimeModel> {
    let map = microsteer::config::authority_map(config).map_err(|e| usage(e.to_string()))?;
    let follower = &config.control.follower;
    Ok(TimeModel {
        field: map,
        cruise_um_s: follower.cruise_um_s,
        margin: follower.speed_margin,
    })
}
