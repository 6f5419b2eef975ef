//! Writes CityNav landmark maps of an episode along its teacher path.
//! `cargo run --release -p aeronav-world --example landmark_map_demo -- OUT_DIR [INDEX]`
use aeronav_world::episode::{generate_split, Split, SplitOptions};
use aeronav_world::{LandmarkMapConfig, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).cloned().unwrap_or_else(|| ".".into()));
    let index: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let eps = generate_split(Split::ValUnseen, index + 1, &SplitOptions::default())?;
    let e = &eps[index];
    let world = World::generate(
        e.world_seed().unwrap_or(0),
        &SplitOptions::default().world_config,
    )?;
    let cn = e.citynav.as_ref().ok_or("no CityNav task")?;
    println!("{}: {}", e.id, e.instruction);
    let mut map = world.landmark_map(e, LandmarkMapConfig::default());
    let n = cn.teacher_path.len();
    for (k, p) in cn.teacher_path.iter().enumerate() {
        map.mark_view(&p.view_corners(cn.ground_level));
        if k == 0 || k == n / 2 || k == n - 1 {
            map.render_rgb(p.xy(), p.heading_deg(), None)
                .save_png(&out.join(format!("map_{k:03}.png")))?;
            map.render_rgb(p.xy(), p.heading_deg(), Some(&world))
                .save_png(&out.join(format!("map_ortho_{k:03}.png")))?;
            world
                .citynav_view(p, 224, 224)?
                .save_png(&out.join(format!("view_{k:03}.png")))?;
        }
    }
    Ok(())
}
