//! Spatial language: directions, distances, object descriptions and
//! relations between objects and landmarks, shared by the instruction
//! generator and the oracle commander.

use crate::geom::{self, Point};
use crate::layout::{Landmark, LandmarkCategory, ObjectCategory, Shape, SizeClass, WorldObject};

const CARDINALS: [&str; 8] = [
    "north",
    "northeast",
    "east",
    "southeast",
    "south",
    "southwest",
    "west",
    "northwest",
];

/// Eight-way compass name of a bearing in degrees.
pub fn cardinal(bearing_deg: f64) -> &'static str {
    let k = ((geom::normalize_deg(bearing_deg) + 22.5) / 45.0).floor() as usize % 8;
    CARDINALS[k]
}

/// Clock position (1–12, 12 straight ahead, 3 to the right) of a bearing
/// relative to the current heading.
pub fn clock(relative_deg: f64) -> u32 {
    let k = (geom::normalize_deg(relative_deg) / 30.0).round() as u32 % 12;
    if k == 0 {
        12
    } else {
        k
    }
}

/// "about 150 meters" (rounded to 10 m below 100 m, to 50 m above).
pub fn distance_phrase(d: f64) -> String {
    if d < 12.0 {
        "just a few meters".into()
    } else if d < 100.0 {
        format!("about {} meters", ((d / 10.0).round() * 10.0) as i64)
    } else {
        format!("about {} meters", ((d / 50.0).round() * 50.0) as i64)
    }
}

/// How to turn towards a relative bearing (degrees, clockwise positive).
pub fn turn_phrase(relative_deg: f64) -> &'static str {
    let r = geom::wrap_deg_signed(relative_deg);
    let a = r.abs();
    let right = r > 0.0;
    if a < 20.0 {
        "keep going straight"
    } else if a < 65.0 {
        if right {
            "bear right"
        } else {
            "bear left"
        }
    } else if a < 120.0 {
        if right {
            "turn right"
        } else {
            "turn left"
        }
    } else if a < 160.0 {
        if right {
            "turn sharply right"
        } else {
            "turn sharply left"
        }
    } else {
        "turn around"
    }
}

/// Which optional parts an object description includes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Detail {
    pub shape: bool,
    pub size: bool,
}

/// "red-roofed L-shaped house", "white car", "large round storage tank".
pub fn describe_object(o: &WorldObject, detail: Detail) -> String {
    let a = &o.attributes;
    let mut words: Vec<String> = Vec::new();
    if detail.size && a.size != SizeClass::Medium {
        words.push(a.size.adjective().to_string());
    }
    let shape_word = match a.shape {
        Shape::Rectangular | Shape::Irregular => None,
        s => Some(s.adjective()),
    };
    match o.category {
        c if c.has_roof() => {
            words.push(format!("{}-roofed", a.colour.replace(' ', "-")));
            if detail.shape {
                if let Some(s) = shape_word {
                    words.push(s.into());
                }
            }
        }
        ObjectCategory::SwimmingPool | ObjectCategory::Fountain | ObjectCategory::SoccerField => {
            if detail.shape {
                if let Some(s) = shape_word {
                    words.push(s.into());
                }
            }
        }
        _ => {
            words.push(a.colour.clone());
            if detail.shape && !o.category.is_vehicle() {
                if let Some(s) = shape_word {
                    words.push(s.into());
                }
            }
        }
    }
    words.push(o.category.noun().into());
    words.join(" ")
}

/// How an object relates to a landmark: "in Oak Park", "just north of City
/// Hall", "on the east side of 3rd Avenue", "right next to the water tower".
pub fn relation(o: &WorldObject, lm: &Landmark) -> String {
    let inside = geom::polygon_contains(&lm.polygon, o.centroid);
    let gap = geom::point_polygon_distance(&lm.polygon, o.centroid);
    let dir = cardinal(geom::bearing_deg(lm.centroid, o.centroid));
    match lm.category {
        LandmarkCategory::Road => {
            let b = geom::Bounds::of_points(&lm.polygon);
            let side = if b.width() < b.height() {
                if o.centroid[0] > b.centre()[0] {
                    "east"
                } else {
                    "west"
                }
            } else if o.centroid[1] > b.centre()[1] {
                "north"
            } else {
                "south"
            };
            if inside {
                format!("on {}", lm.name)
            } else if gap < 40.0 {
                format!("on the {side} side of {}", lm.name)
            } else {
                format!("{dir} of {}", lm.name)
            }
        }
        LandmarkCategory::ParkingLot | LandmarkCategory::Park | LandmarkCategory::Plaza
            if inside =>
        {
            format!("in {}", lm.name)
        }
        LandmarkCategory::SportsField if inside => format!("at {}", lm.name),
        LandmarkCategory::Bridge | LandmarkCategory::Water if inside => format!("on {}", lm.name),
        _ if gap < 12.0 => format!("right next to {}", lm.name),
        _ if gap < 60.0 => format!("just {dir} of {}", lm.name),
        _ => format!("{dir} of {}", lm.name),
    }
}

/// Upper-cases the first letter.
pub fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().collect::<String>() + c.as_str(),
        None => String::new(),
    }
}

/// "one", "two", ... for small counts.
pub fn count_word(n: usize) -> String {
    const W: [&str; 11] = [
        "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
    ];
    W.get(n)
        .map(|s| s.to_string())
        .unwrap_or_else(|| n.to_string())
}

/// Position relative to a viewer: bearing, relative bearing and distance.
pub fn relative(from: Point, heading_deg: f64, to: Point) -> (f64, f64, f64) {
    let bearing = geom::bearing_deg(from, to);
    (
        bearing,
        geom::wrap_deg_signed(bearing - heading_deg),
        geom::dist(from, to),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compass_and_clock() {
        assert_eq!(cardinal(0.0), "north");
        assert_eq!(cardinal(44.0), "northeast");
        assert_eq!(cardinal(135.0), "southeast");
        assert_eq!(cardinal(350.0), "north");
        assert_eq!(cardinal(-90.0), "west");
        assert_eq!(clock(0.0), 12);
        assert_eq!(clock(90.0), 3);
        assert_eq!(clock(-90.0), 9);
        assert_eq!(clock(200.0), 7);
        assert_eq!(distance_phrase(143.0), "about 150 meters");
        assert_eq!(distance_phrase(47.0), "about 50 meters");
        assert_eq!(turn_phrase(90.0), "turn right");
        assert_eq!(turn_phrase(-170.0), "turn around");
    }
}
