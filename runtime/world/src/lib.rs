//! The built-in procedural aerial world: imagery, observations, action spaces, episodes, commanders and benchmark metrics.

pub mod error;
pub mod frame;
pub mod geom;
pub mod layout;
mod names;
mod noise;
pub mod pose;
pub mod render;
pub mod world;

pub use error::WorldError;
pub use frame::RgbFrame;
pub use layout::{CityLayout, WorldConfig};
pub use pose::{AvdnPose, CityNavPose};
pub use world::World;
