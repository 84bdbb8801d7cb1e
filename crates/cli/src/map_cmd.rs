//! `indrive map ...`: the road network from the command line.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indrive_world::map::agreement;
use indrive_world::map::reading::Reading;
use indrive_world::map::towns;
use indrive_world::RoadMap;

#[derive(Args)]
pub struct MapArgs {
    #[command(subcommand)]
    command: MapCommand,
}

#[derive(Subcommand)]
enum MapCommand {
    /// Names the built-in towns
    List {
        #[arg(long)]
        json: bool,
    },
    /// Roads, lanes, junctions, driving length and extent of a map
    Info {
        /// An .xodr file or the name of a built-in town
        map: String,
        #[arg(long)]
        json: bool,
    },
    /// Waypoints, topology and projections in the schema of CARLA's readings
    Waypoints {
        map: String,
        /// Distance between waypoints along each lane, in metres
        #[arg(long, default_value_t = 2.0)]
        spacing: f64,
        /// A JSON list of {"qx": .., "qy": ..} points to project onto the nearest driving lane
        #[arg(long)]
        project: Option<PathBuf>,
        /// Answer projections as CARLA's library does (nearest chord, s walked along it)
        /// instead of with the true foot point on the lane centre
        #[arg(long)]
        carla_projection: bool,
        /// Write to this file instead of standard output
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// Compares our reading of a map with another (CARLA's) reading of it
    Compare {
        map: String,
        /// A reading in the schema of shared/maps/*.carla-waypoints.json
        reading: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Writes a map (a built-in town, say) as an OpenDRIVE file
    Xodr {
        map: String,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Renders a map to PNG: lanes, markings, sidewalks, junctions, traffic lights
    Render {
        map: String,
        #[arg(short, long, default_value = "map.png")]
        output: PathBuf,
        /// Pixels per metre
        #[arg(long, default_value_t = 4.0)]
        scale: f64,
    },
    /// Generates a CARLA-like town and writes it as OpenDRIVE
    Generate {
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Junction grid columns
        #[arg(long, default_value_t = 4)]
        cols: usize,
        /// Junction grid rows
        #[arg(long, default_value_t = 3)]
        rows: usize,
        /// Distance between neighbouring junction centres, in metres
        #[arg(long, default_value_t = 100.0)]
        block: f64,
        /// Share of grid edges dropped at random (keeping the town connected)
        #[arg(long, default_value_t = 0.2)]
        drop: f64,
        #[arg(short, long)]
        output: PathBuf,
    },
}

/// Loads MAP: a built-in town by name, otherwise an .xodr path.
pub fn load_map(spec: &str) -> Result<RoadMap> {
    Ok(towns::load(spec)?)
}

/// The OpenDRIVE text of MAP, its name, and its path when it is a file.
pub fn map_text(spec: &str) -> Result<(String, String, Option<PathBuf>)> {
    let (text, path) = towns::source(spec)?;
    Ok((text, spec.to_string(), path))
}

/// Prints one JSON object on one line: the last line of every command given `--json`.
pub fn json_line(v: &serde_json::Value) {
    println!("{}", serde_json::to_string(v).expect("json"));
}

pub fn run(args: MapArgs) -> Result<()> {
    match args.command {
        MapCommand::List { json } => {
            if json {
                json_line(&serde_json::json!({ "towns": towns::NAMES }));
            } else {
                for (name, about) in towns::NAMES.iter().zip(towns::ABOUT) {
                    println!("{name:12} {about}");
                }
            }
        }
        MapCommand::Info { map, json } => {
            let t0 = Instant::now();
            let m = load_map(&map)?;
            let load_ms = t0.elapsed().as_secs_f64() * 1e3;
            let info = m.info();
            if json {
                let mut v = serde_json::to_value(&info)?;
                v["load_ms"] = load_ms.into();
                json_line(&v);
            } else {
                println!("map            {}", info.source);
                println!("roads          {}", info.roads);
                println!("junctions      {}", info.junctions);
                println!("driving lanes  {} (lane sections)", info.driving_lanes);
                println!("driving length {:.1} m", info.driving_length_m);
                println!("traffic lights {}", info.traffic_lights);
                println!(
                    "extent         x {:.1} .. {:.1}, y {:.1} .. {:.1} ({:.0} m x {:.0} m)",
                    info.extent[0],
                    info.extent[2],
                    info.extent[1],
                    info.extent[3],
                    info.width_m,
                    info.height_m
                );
                println!("loaded in      {load_ms:.1} ms");
            }
        }
        MapCommand::Waypoints {
            map,
            spacing,
            project,
            carla_projection,
            output,
        } => {
            if !(spacing > 0.0 && spacing.is_finite()) {
                bail!("--spacing must be a positive number of metres, got {spacing}");
            }
            let m = load_map(&map)?;
            let queries = match project {
                Some(p) => read_queries(&p)?,
                None => vec![],
            };
            let mut reading = Reading::of(&m, spacing, &queries);
            if carla_projection {
                let carla = indrive_world::map::carla_compat::CarlaProjector::build(&m);
                for p in &mut reading.projections {
                    if let Some(w) = carla.project(&m, p.qx, p.qy) {
                        p.nearest = (&w).into();
                    }
                }
            }
            let text = serde_json::to_string_pretty(&reading)?;
            match output {
                Some(path) => std::fs::write(&path, text)
                    .with_context(|| format!("writing {}", path.display()))?,
                None => println!("{text}"),
            }
        }
        MapCommand::Compare { map, reading, json } => {
            let m = load_map(&map)?;
            let text = std::fs::read_to_string(&reading)
                .with_context(|| format!("reading {}", reading.display()))?;
            let theirs: Reading = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a map reading", reading.display()))?;
            let a = agreement::compare(&m, &theirs);
            if json {
                json_line(&serde_json::to_value(&a)?);
            } else {
                println!("{}", a.summary());
                println!("agreement: {}", if a.passes() { "PASS" } else { "FAIL" });
            }
        }
        MapCommand::Xodr { map, output } => {
            let text = match towns::xodr(&map) {
                Some(text) => text,
                None => std::fs::read_to_string(&map).with_context(|| format!("reading {map}"))?,
            };
            // Check it reads before writing it anywhere.
            RoadMap::from_xodr(&text, &map)?;
            indrive_world::atomic_write(&output, text.as_bytes())
                .with_context(|| format!("writing {}", output.display()))?;
            eprintln!("wrote {}", output.display());
        }
        MapCommand::Render { map, output, scale } => {
            let m = load_map(&map)?;
            indrive_world::render::render_map_png(&m, scale, &output)
                .with_context(|| format!("writing {}", output.display()))?;
            eprintln!("wrote {}", output.display());
        }
        MapCommand::Generate {
            seed,
            cols,
            rows,
            block,
            drop,
            output,
        } => {
            let params = indrive_world::map::generate::TownParams {
                seed,
                cols,
                rows,
                block,
                drop,
                ..Default::default()
            };
            params.check()?;
            let text =
                indrive_world::map::generate::generate_xodr(&params, &format!("generated-{seed}"));
            // Read it back before writing: a town we cannot load is never written.
            RoadMap::from_xodr(&text, &output.display().to_string())
                .context("the generated town does not load")?;
            indrive_world::atomic_write(&output, text.as_bytes())
                .with_context(|| format!("writing {}", output.display()))?;
            eprintln!("wrote {}", output.display());
        }
    }
    Ok(())
}

#[derive(serde::Deserialize)]
struct Query {
    qx: f64,
    qy: f64,
}

fn read_queries(path: &Path) -> Result<Vec<(f64, f64)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let q: Vec<Query> = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: expected a JSON list of {{\"qx\": x, \"qy\": y}}",
            path.display()
        )
    })?;
    Ok(q.into_iter().map(|q| (q.qx, q.qy)).collect())
}
