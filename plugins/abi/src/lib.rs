//! The aeronav plugin ABI: the C header `include/aeronav_plugin.h` (the source of truth) and its
//! `#[repr(C)]` Rust mirror in [`ffi`], plus the safe vocabulary both sides of the boundary share:
//! [`Status`], [`PluginKind`], [`DType`], and [`TensorView`], the checked reading of a raw tensor.
//!
//! The plugin SDK (aeronav-plugin-sdk) uses this crate to export plugins, the plugin host
//! (aeronav-plugin-host) uses it to load them. Neither side needs to repeat the validation of
//! tensor views: [`TensorView::from_raw`] is the single place where a raw view becomes a slice.

pub mod ffi;
mod tensor;

pub use tensor::{Dim, Element, Shape, ShapeError, TensorProblem, TensorView};

use std::fmt;

/// The ABI version this crate mirrors (`AERONAV_PLUGIN_ABI_VERSION`).
pub const ABI_VERSION: u32 = 1;
/// Name of the one symbol every plugin exports (`AERONAV_PLUGIN_ENTRY_SYMBOL`).
pub const ENTRY_SYMBOL: &str = "aeronav_plugin_entry";
/// The same name as a NUL-terminated byte string, as `libloading` wants it.
pub const ENTRY_SYMBOL_NUL: &[u8] = b"aeronav_plugin_entry\0";
/// `AERONAV_TENSOR_MAX_NDIM`.
pub const MAX_NDIM: usize = 8;
/// `AERONAV_PLUGIN_DESCRIPTOR_V1_SIZE`: hosts refuse descriptors whose `struct_size` is smaller.
pub const DESCRIPTOR_V1_SIZE: u32 = std::mem::size_of::<ffi::PluginDescriptor>() as u32;

/// Status codes (`AERONAV_PLUGIN_OK`, `AERONAV_PLUGIN_ERR_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Status {
    Ok,
    InvalidArgument,
    InvalidConfig,
    InvalidInput,
    Failed,
    Panic,
    Poisoned,
}

impl Status {
    pub const ALL: [Status; 7] = [
        Status::Ok,
        Status::InvalidArgument,
        Status::InvalidConfig,
        Status::InvalidInput,
        Status::Failed,
        Status::Panic,
        Status::Poisoned,
    ];

    /// The integer that crosses the boundary.
    pub const fn code(self) -> ffi::Status {
        match self {
            Status::Ok => 0,
            Status::InvalidArgument => 1,
            Status::InvalidConfig => 2,
            Status::InvalidInput => 3,
            Status::Failed => 4,
            Status::Panic => 5,
            Status::Poisoned => 6,
        }
    }

    /// `None` for codes this ABI version does not define (a host reports those as such).
    pub fn from_code(code: ffi::Status) -> Option<Status> {
        Status::ALL.into_iter().find(|s| s.code() == code)
    }

    /// The C macro name, for messages.
    pub const fn c_name(self) -> &'static str {
        match self {
            Status::Ok => "AERONAV_PLUGIN_OK",
            Status::InvalidArgument => "AERONAV_PLUGIN_ERR_INVALID_ARGUMENT",
            Status::InvalidConfig => "AERONAV_PLUGIN_ERR_INVALID_CONFIG",
            Status::InvalidInput => "AERONAV_PLUGIN_ERR_INVALID_INPUT",
            Status::Failed => "AERONAV_PLUGIN_ERR_FAILED",
            Status::Panic => "AERONAV_PLUGIN_ERR_PANIC",
            Status::Poisoned => "AERONAV_PLUGIN_ERR_POISONED",
        }
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let text = match self {
            Status::Ok => "ok",
            Status::InvalidArgument => "invalid argument",
            Status::InvalidConfig => "invalid configuration",
            Status::InvalidInput => "invalid input",
            Status::Failed => "failed",
            Status::Panic => "panic",
            Status::Poisoned => "poisoned by an earlier panic",
        };
        f.write_str(text)
    }
}

/// What a plugin does (`AERONAV_PLUGIN_KIND_*`). In JSON (bundle manifests, `plugins list`) a kind
/// is written in snake case: `"map_builder"`, `"history_cropper"`, `"decision"`, `"action_grouping"`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum PluginKind {
    /// Builds the global map R_t from the views seen so far (hstf).
    MapBuilder,
    /// Crops map features around past waypoints for spatio-temporal attention (sta).
    HistoryCropper,
    /// Turns head outputs into MOVE / ASK / STOP (pnaq).
    Decision,
    /// Parses, groups and remembers discrete action tokens (action-grouping).
    ActionGrouping,
}

impl PluginKind {
    pub const ALL: [PluginKind; 4] = [
        PluginKind::MapBuilder,
        PluginKind::HistoryCropper,
        PluginKind::Decision,
        PluginKind::ActionGrouping,
    ];

    pub const fn code(self) -> u32 {
        match self {
            PluginKind::MapBuilder => 1,
            PluginKind::HistoryCropper => 2,
            PluginKind::Decision => 3,
            PluginKind::ActionGrouping => 4,
        }
    }

    pub fn from_code(code: u32) -> Option<PluginKind> {
        PluginKind::ALL.into_iter().find(|k| k.code() == code)
    }

    /// The snake-case name used in manifests and listings.
    pub const fn name(self) -> &'static str {
        match self {
            PluginKind::MapBuilder => "map_builder",
            PluginKind::HistoryCropper => "history_cropper",
            PluginKind::Decision => "decision",
            PluginKind::ActionGrouping => "action_grouping",
        }
    }

    pub fn from_name(name: &str) -> Option<PluginKind> {
        PluginKind::ALL.into_iter().find(|k| k.name() == name)
    }
}

impl fmt::Display for PluginKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Element type of a tensor (`AERONAV_DTYPE_*`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    U8,
    F32,
    F64,
    I32,
    I64,
}

impl DType {
    pub const ALL: [DType; 5] = [DType::U8, DType::F32, DType::F64, DType::I32, DType::I64];

    pub const fn code(self) -> ffi::DType {
        match self {
            DType::U8 => 1,
            DType::F32 => 2,
            DType::F64 => 3,
            DType::I32 => 4,
            DType::I64 => 5,
        }
    }

    pub fn from_code(code: ffi::DType) -> Option<DType> {
        DType::ALL.into_iter().find(|d| d.code() == code)
    }

    /// Bytes per element; also the alignment the data pointer must have.
    pub const fn size(self) -> usize {
        match self {
            DType::U8 => 1,
            DType::F32 | DType::I32 => 4,
            DType::F64 | DType::I64 => 8,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            DType::U8 => "u8",
            DType::F32 => "f32",
            DType::F64 => "f64",
            DType::I32 => "i32",
            DType::I64 => "i64",
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_match_the_header() {
        for s in Status::ALL {
            assert_eq!(Status::from_code(s.code()), Some(s));
        }
        assert_eq!(Status::from_code(7), None);
        assert_eq!(Status::from_code(-1), None);
        assert_eq!(Status::Ok.code(), 0);
        assert_eq!(Status::Poisoned.code(), 6);
        for k in PluginKind::ALL {
            assert_eq!(PluginKind::from_code(k.code()), Some(k));
            assert_eq!(PluginKind::from_name(k.name()), Some(k));
        }
        assert_eq!(PluginKind::from_code(0), None);
        assert_eq!(PluginKind::MapBuilder.code(), 1);
        assert_eq!(PluginKind::ActionGrouping.code(), 4);
        for d in DType::ALL {
            assert_eq!(DType::from_code(d.code()), Some(d));
        }
        assert_eq!(DType::from_code(0), None);
        assert_eq!(DType::I64.code(), 5);
    }

    #[test]
    fn kinds_and_dtypes_serialize_as_their_names() {
        for k in PluginKind::ALL {
            assert_eq!(
                serde_json::to_string(&k).unwrap(),
                format!("\"{}\"", k.name())
            );
            let back: PluginKind = serde_json::from_str(&format!("\"{}\"", k.name())).unwrap();
            assert_eq!(back, k);
        }
        for d in DType::ALL {
            assert_eq!(
                serde_json::to_string(&d).unwrap(),
                format!("\"{}\"", d.name())
            );
        }
    }

    #[test]
    fn descriptor_v1_size_on_64_bit_targets() {
        if std::mem::size_of::<usize>() == 8 {
            assert_eq!(DESCRIPTOR_V1_SIZE, 72);
            assert_eq!(std::mem::size_of::<ffi::Tensor>(), 40);
        }
    }
}
