//! `microsteer render`: one frame of the simulated camera, written to an image file.

use std::path::{Path, PathBuf};

use microsteer::rig::image_file::write_image;
use microsteer::rig::sim::{Scene, SimRig};
use microsteer::rig::{Camera, VirtualClock};

use super::{load_config, usage};

#[derive(clap::Args)]
pub struct RenderArgs {
    /// What is under the microscope: particles or marker-plate.
    #[arg(long, default_value = "particles")]
    scene: Scene,
    /// Output image (.png recommended).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the twin (bead placement, drift, camera noise); default sim.seed.
    #[arg(long)]
    seed: Option<u64>,
}

pub fn run(args: RenderArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let mut config = load_config(config)?;
    if let Some(seed) = args.seed {
        config.sim.seed = seed;
    }
    let scene = args.scene;
    let rig = SimRig::new(&config).map_err(|e| usage(e.to_string()))?;
    rig.handle().set_scene(scene);
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let frame = camera.next_frame()?;
    let path = args.out.to_string_lossy();
    write_image(&path, &frame)?;
    let t = rig.renderer().transform();
    println!(
        "wrote {path}: {} x {} px, {scene:?} (simulated), seed {}, true scale {} um/px, rotation {:.3} deg, rig origin at ({:.2}, {:.2}) px",
        frame.width,
        frame.height,
        config.sim.seed,
        t.um_per_px,
        t.rotation_rad.to_degrees(),
        t.origin_px[0],
        t.origin_px[1]
    );
    Ok(())
}
