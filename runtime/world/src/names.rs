//! Name pools for streets and landmarks.

pub(crate) const STREET_NAMES: &[&str] = &[
    "Main",
    "Oak",
    "Pine",
    "Maple",
    "Cedar",
    "Elm",
    "Park",
    "Lake",
    "Hill",
    "Church",
    "Market",
    "Union",
    "Washington",
    "Spring",
    "Walnut",
    "Chestnut",
    "Willow",
    "Franklin",
    "Jefferson",
    "Madison",
    "Grant",
    "Highland",
    "Ridge",
    "Mill",
    "Center",
    "Harbor",
    "Lincoln",
    "Sunset",
    "Forest",
    "Garden",
    "Broad",
    "Water",
    "Front",
    "King",
    "Queen",
    "Orchard",
];

pub(crate) const PARK_NAMES: &[&str] = &[
    "Oak Park",
    "Maple Park",
    "Lincoln Park",
    "Willow Park",
    "Cedar Green",
    "Victory Park",
    "Elm Commons",
    "Juniper Park",
    "Heritage Park",
    "Founders Park",
    "Liberty Park",
    "Meadow Park",
    "Sycamore Park",
    "Aspen Park",
    "Chestnut Park",
    "Birch Park",
    "Laurel Park",
];

pub(crate) const PLAZA_NAMES: &[&str] = &[
    "Liberty Plaza",
    "Union Square",
    "Market Square",
    "Civic Plaza",
    "Fountain Square",
];

pub(crate) const RIVER_NAMES: &[&str] = &[
    "Elm River",
    "Silver River",
    "Mill River",
    "Crane River",
    "Stone River",
    "Willow River",
    "Fox River",
    "Clear River",
];

/// Names are stored as they read inside a sentence ("the Grand Hotel").
pub(crate) const CIVIC_BUILDING_NAMES: &[&str] = &[
    "City Hall",
    "the Central Library",
    "the Grand Hotel",
    "Memorial Hospital",
    "the Union Bank Tower",
    "the Museum of Art",
    "the County Courthouse",
    "the Central Post Office",
    "the Convention Center",
    "the Science Center",
    "the Metro Station",
    "the Harbor Office Center",
    "the Opera House",
    "the Plaza Hotel",
    "the Regional Medical Center",
    "the Tech Park Office",
];

pub(crate) const CHURCH_NAMES: &[&str] = &[
    "St. Mary's Church",
    "St. Paul's Church",
    "Grace Church",
    "Trinity Church",
    "First Baptist Church",
    "St. John's Church",
];

pub(crate) const SCHOOL_NAMES: &[&str] = &[
    "Lincoln High School",
    "Jefferson Elementary School",
    "Washington Middle School",
    "Roosevelt High School",
    "Kennedy Academy",
    "Riverside School",
];

pub(crate) const STADIUM_NAMES: &[&str] = &["City Stadium", "Memorial Stadium", "Riverside Arena"];

pub(crate) const INDUSTRIAL_NAMES: &[&str] = &[
    "the Acme Warehouse",
    "the Northside Depot",
    "the Central Freight Terminal",
    "the Metro Logistics Center",
    "the Harbor Storage Yard",
    "Union Mills",
];

pub(crate) const SPORTS_NAMES: &[&str] = &[
    "the Central Sports Fields",
    "the Memorial Athletic Fields",
    "the Northside Tennis Center",
    "Riverside Athletic Park",
    "the Eastside Recreation Ground",
];

pub(crate) fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (1, r) if r != 11 => "st",
        (2, r) if r != 12 => "nd",
        (3, r) if r != 13 => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

#[cfg(test)]
mod tests {
    #[test]
    fn ordinals() {
        assert_eq!(super::ordinal(1), "1st");
        assert_eq!(super::ordinal(12), "12th");
        assert_eq!(super::ordinal(23), "23rd");
    }
}
