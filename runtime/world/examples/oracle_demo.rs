//! Prints an episode's instruction and the oracle's answers along a path that
//! follows the teacher for two steps and then strays.
//! `cargo run --release -p aeronav-world --example oracle_demo [SPLIT] [INDEX]`
use aeronav_world::episode::{generate_split, Split, SplitOptions};
use aeronav_world::{AvdnPose, CityLayout, Commander, CommanderContext, Dialogue, OracleCommander};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let split = Split::parse(args.get(1).map(String::as_str).unwrap_or("val-unseen"))?;
    let index: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let eps = generate_split(split, index + 1, &SplitOptions::default())?;
    let e = &eps[index];
    let layout = CityLayout::generate(
        e.world_seed().unwrap_or(0),
        &SplitOptions::default().world_config,
    )?;
    let avdn = e.avdn.as_ref().ok_or("episode without an AVDN task")?;
    println!("{}: {}\n", e.id, e.instruction);
    let mut path: Vec<AvdnPose> = avdn.gt_path.iter().take(2).copied().collect();
    let last = *path.last().unwrap();
    // Stray 120 m to the side of the last heading.
    let r = aeronav_world::geom::heading_right(last.heading);
    path.push(AvdnPose::new(
        last.x + 120.0 * r[0],
        last.y + 120.0 * r[1],
        last.side,
        last.heading,
    ));
    let mut dialogue = Dialogue::new(e.instruction.clone());
    let mut oracle = OracleCommander::for_episode(e, 0);
    let questions = [
        "Which way now?",
        "How far is it?",
        "Is this the building?",
        "What does it look like?",
        "I'm lost, help?",
    ];
    for (step, pose) in path.iter().enumerate() {
        for q in questions.iter().skip(step).take(2) {
            let answer = {
                let ctx =
                    CommanderContext::new(Some(&layout), e, *pose, &path[..step], step, &dialogue);
                oracle.answer(q, &ctx)
            };
            dialogue.record(step, q, &answer);
        }
    }
    println!(
        "{}\n\nquestions asked: {}",
        dialogue.to_avdn_string().replace(" [QUE]", "\n[QUE]"),
        dialogue.questions()
    );
    Ok(())
}
