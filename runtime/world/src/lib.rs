//! aeronav-world: the built-in procedural aerial world and the benchmark
//! machinery around it.
//!
//! * [`World`] — a city generated from a seed ([`CityLayout`] + orthophoto +
//!   height raster), with AVDN views ([`World::avdn_view`]), CityNav views and
//!   depth ([`World::citynav_view`], [`World::citynav_depth`]) and CityNav's
//!   landmark map ([`landmap::LandmarkMap`]).
//! * [`actions`] — AVDN, CityNav and AerialVLA action spaces with the
//!   benchmarks' exact semantics, and CityNav's look-ahead teacher.
//! * [`episode`] — episodes with instructions, goals, teacher paths, splits
//!   and difficulty bins; [`import`] reads AVDN and CityNav episode files.
//! * [`commander`] — online dialogue: oracle, human and silent commanders.
//! * [`metrics`] / [`metrics_io`] — SR, OSR, SPL, GP, NE exactly as the
//!   benchmarks' evaluation code computes them, and the JSON-lines reader
//!   behind `aeronav metrics`.
//!
//! Coordinates are metres with x east and y north; headings are compass
//! degrees (0 = north, 90 = east) except CityNav yaw (radians, 0 = east,
//! counter-clockwise), which keeps CityNav's convention.

// Index loops over RGB channels and small fixed matrices read better than iterator chains.
#![allow(clippy::needless_range_loop)]

pub mod actions;
pub mod commander;
pub mod episode;
pub mod error;
pub mod frame;
pub mod geom;
pub mod import;
pub mod landmap;
pub mod language;
pub mod layout;
pub mod metrics;
pub mod metrics_io;
mod names;
mod noise;
pub mod pose;
pub mod render;
pub mod world;

pub use actions::{
    aerialvla_step, avdn_step, avdn_step_strict, citynav_step, AvdnAction, AvdnStage,
    AvdnStepOutcome, CityNavAction, WaypointState,
};
pub use commander::{
    Commander, CommanderContext, Dialogue, HumanCommander, NoCommander, OracleCommander,
};
pub use episode::{
    generate_split, load_episodes, parse_episodes, save_episodes, Difficulty, Episode, Split,
    SplitOptions,
};
pub use error::WorldError;
pub use frame::RgbFrame;
pub use landmap::{LandmarkMap, LandmarkMapConfig, MapRegion};
pub use layout::{CityLayout, WorldConfig};
pub use pose::{AvdnPose, CityNavPose};
pub use world::World;
