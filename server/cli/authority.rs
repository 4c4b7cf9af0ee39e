//! `microsteer authority`: the largest speed the coils can give a bead in every direction, at
//! one point (`--x-um X --y-um Y`) or over the camera view's grid (`--grid W,H --out map.json`),
//! on the wgpu backend when there is an adapter, else on the CPU.

use std::path::{Path, PathBuf};

use microsteer::authority::{self, AuthorityMap, DEFAULT_DIRECTIONS};
use microsteer::gpu::{authority_backend, BackendChoice};
use microsteer::physics::Currents;
use microsteer::planning::{GridBounds, GridSpec};
use nalgebra::Vector2;

use super::{check_currents, check_point, load_config, usage};

#[derive(clap::Args)]
pub struct AuthorityArgs {
    /// x of the point in the rig frame [um].
    #[arg(
        long,
        allow_hyphen_values = true,
        requires = "y_um",
        conflicts_with = "grid"
    )]
    x_um: Option<f64>,
    /// y of the point in the rig frame [um].
    #[arg(long, allow_hyphen_values = true, requires = "x_um")]
    y_um: Option<f64>,
    /// The whole map over the camera view: WxH cells (with --out).
    #[arg(long, value_parser = microsteer::planning::parse_cells, requires = "out")]
    grid: Option<(u32, u32)>,
    /// Where the whole map goes (JSON).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Directions of the map (every 360/D deg from +x); a point always reports every 5 deg.
    #[arg(long, default_value_t = DEFAULT_DIRECTIONS)]
    directions: usize,
    /// With --grid: also |B| and grad(B^2) per cell for these currents [A] (+x,-x,+y,-y).
    #[arg(long, allow_hyphen_values = true, requires = "grid")]
    currents: Option<Currents>,
    /// auto (wgpu if an adapter exists, else the CPU), wgpu or cpu.
    #[arg(long, default_value = "auto")]
    backend: BackendChoice,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Degrees of direction `k` of `count`, as a JSON key ("0", "5", ..., or "2.5").
fn degrees_key(k: usize, count: usize) -> String {
    let deg = 360.0 * k as f64 / count as f64;
    format!("{}", (deg * 1e6).round() / 1e6)
}

pub fn run(args: AuthorityArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let model = microsteer::config::force_model(&config).map_err(|e| usage(e.to_string()))?;
    let limit = config.coils.max_current_a;
    if let Some(c) = &args.currents {
        check_currents(&config, c)?;
    }
    if let Err(e) = authority::directions(args.directions) {
        return Err(usage(format!("--directions: {e}")));
    }
    let (point, grid) = match (args.x_um.zip(args.y_um), args.grid) {
        (Some(p), None) => (Some(p), None),
        (None, Some(g)) => (None, Some(g)),
        _ => {
            return Err(usage(
                "give either --x-um X --y-um Y, or --grid W,H --out map.json",
            ))
        }
    };
    let backend = authority_backend(args.backend)?;
    if let Some((x_um, y_um)) = point {
        check_point(&config, x_um, y_um)?;
        let speeds = authority::speeds_at(
            &model,
            Vector2::new(x_um, y_um),
            limit,
            DEFAULT_DIRECTIONS,
            backend.as_ref(),
        )?;
        if args.json {
            let by_deg: serde_json::Map<String, serde_json::Value> = speeds
                .iter()
                .enumerate()
                .map(|(k, v)| (degrees_key(k, speeds.len()), (*v).into()))
                .collect();
            let out = serde_json::json!({
                "backend": backend.name(),
                "x_um": x_um,
                "y_um": y_um,
                "max_speed_um_s": by_deg,
            });
            println!("{out}");
            return Ok(());
        }
        println!("point          ({x_um}, {y_um}) um, currents within {limit} A");
        println!("backend        {}", backend.describe());
        for (k, v) in speeds.iter().enumerate() {
            println!("{:>5} deg      {v:.2} um/s", degrees_key(k, speeds.len()));
        }
        return Ok(());
    }
    let (w, h) = grid.unwrap_or_default();
    let out = args.out.unwrap_or_default();
    let grid = GridSpec::new(GridBounds::camera_view(&config.camera), w, h)
        .map_err(|e| usage(format!("--grid: {e}")))?;
    let map = AuthorityMap::compute(&model, grid, limit, args.directions, backend.as_ref())?;
    let field = match &args.currents {
        Some(c) => Some(authority::field_map(&model, &grid, c, backend.as_ref())?),
        None => None,
    };
    let b = grid.bounds();
    let cells: Vec<&[f64]> = map.speeds_um_s.chunks(map.directions).collect();
    let slowest: Vec<f64> = cells
        .iter()
        .map(|c| c.iter().copied().fold(f64::INFINITY, f64::min))
        .collect();
    let (lo, hi) = map
        .speeds_um_s
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), &v| (l.min(v), h.max(v)));
    let doc = serde_json::json!({
        "backend": map.backend,
        "grid": [w, h],
        "bounds_um": {"x_min": b.x_min_um, "y_min": b.y_min_um, "x_max": b.x_max_um, "y_max": b.y_max_um},
        "cell_order": "row by row from y_min, x_min first: index j * W + i",
        "directions": map.directions,
        "direction_deg": (0..map.directions).map(|k| 360.0 * k as f64 / map.directions as f64).collect::<Vec<_>>(),
        "max_current_a": limit,
        "max_speed_um_s": cells,
        "slowest_um_s": slowest,
        "field": field.as_ref().map(|f| serde_json::json!({
            "currents_a": args.currents.map(|c| c.0),
            "b_mt": f.iter().map(|c| c.b_mt).collect::<Vec<_>>(),
            "grad_b2_mt2_per_mm": f.iter().map(|c| c.grad_b2_mt2_per_mm).collect::<Vec<_>>(),
        })),
    });
    let text = serde_json::to_string(&doc)?;
    std::fs::write(&out, text)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", out.display()))?;
    if args.json {
        let summary = serde_json::json!({
            "backend": map.backend,
            "out": out.display().to_string(),
            "grid": [w, h],
            "directions": map.directions,
            "min_speed_um_s": lo,
            "max_speed_um_s": hi,
        });
        println!("{summary}");
    } else {
        println!("backend        {}", backend.describe());
        println!(
            "map            {w} x {h} cells x {} directions -> {}",
            map.directions,
            out.display()
        );
        println!("speeds         {lo:.1} .. {hi:.1} um/s");
    }
    Ok(())
}
