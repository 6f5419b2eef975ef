//! Renders a world to PNG.
//!
//! `render_world SEED OUT.png [SCALE]` writes the overview;
//! `render_world SEED OUT.png view X Y SIDE HEADING [SIZE]` writes an AVDN view.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let out = args.get(2).cloned().unwrap_or_else(|| "world.png".into());
    let t = std::time::Instant::now();
    let w = aeronav_world::World::generate(seed, &aeronav_world::WorldConfig::default())?;
    eprintln!(
        "generated in {:?}: {} objects, {} landmarks, river: {}",
        t.elapsed(),
        w.layout.objects.len(),
        w.layout.landmarks.len(),
        w.layout.landmarks.iter().any(|l| l.name.contains("River"))
    );
    if args.get(3).map(|s| s.as_str()) == Some("view") {
        let p: Vec<f64> = args[4..8]
            .iter()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?;
        let size: u32 = args.get(8).map(|s| s.parse()).transpose()?.unwrap_or(512);
        let pose = aeronav_world::AvdnPose::new(p[0], p[1], p[2], p[3]);
        w.avdn_view(&pose, size, size)?
            .save_png(std::path::Path::new(&out))?;
        return Ok(());
    }
    let scale: f64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1.0);
    w.overview(scale, false)?
        .save_png(std::path::Path::new(&out))?;
    Ok(())
}
