//! `microsteer config`: the configuration itself. `--print-default` writes the default the
//! binary carries (config/sim.toml as it was built), to start a file of one's own:
//! `microsteer config --print-default > rig.toml`, then `microsteer --config rig.toml serve`.

use std::io::Write;

use microsteer::config::DEFAULT_CONFIG_TOML;

use super::usage;

#[derive(clap::Args)]
pub struct ConfigArgs {
    /// Write the built-in default configuration (every key, its unit and its default) to stdout.
    #[arg(long)]
    print_default: bool,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<()> {
    if !args.print_default {
        return Err(usage(
            "say what to do: `microsteer config --print-default` writes the built-in default configuration",
        ));
    }
    let mut out = std::io::stdout().lock();
    out.write_all(DEFAULT_CONFIG_TOML.as_bytes())?;
    out.flush()?;
    Ok(())
}
