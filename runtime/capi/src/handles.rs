//! Live-handle registries. A handle given to C is the address of a value this library keeps in a
//! registry; every call looks the address up before using it, so a freed, foreign or mistyped
//! pointer is an error status instead of a read of freed memory. The lookup is keyed by address, so
//! a freed handle whose address the allocator has handed to a new handle of the same kind aliases
//! that handle: detection is best-effort, as the header says.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};

use aeronav_core::navigator::{Episode, Navigator};

use crate::status::{CallResult, Failure, AERONAV_ERR_BUSY};
use crate::types::aeronav_timing;

/// Everything an episode handle owns: the episode and the C strings its last answers point into.
pub(crate) struct EpisodeSlot {
    pub episode: Episode,
    /// Set under the lock by aeronav_episode_free, for a caller that looked the handle up just
    /// before it was removed.
    pub freed: bool,
    /// The last decision was ASK and no answer has been given since.
    pub awaiting_answer: bool,
    pub question: Option<std::ffi::CString>,
    pub stop_reason: Option<std::ffi::CString>,
    pub token: Option<std::ffi::CString>,
    pub stage_names: Vec<std::ffi::CString>,
    pub timings: Vec<aeronav_timing>,
    pub record_json: Option<std::ffi::CString>,
}

// SAFETY: the raw pointers in `timings` point into `stage_names`, which the slot owns and only
// replaces together with `timings`; nothing else holds them but the C caller, under the documented
// lifetime. The slot is only reached through its Mutex.
unsafe impl Send for EpisodeSlot {}

pub(crate) type EpisodeCell = Mutex<EpisodeSlot>;

static NAVIGATORS: Mutex<BTreeMap<usize, Arc<Navigator>>> = Mutex::new(BTreeMap::new());
static EPISODES: Mutex<BTreeMap<usize, Arc<EpisodeCell>>> = Mutex::new(BTreeMap::new());

/// Registry operations never panic while holding the lock, but a poisoned lock must not turn every
/// later call into a panic either.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

pub(crate) fn register_navigator(nav: Arc<Navigator>) -> usize {
    let key = Arc::as_ptr(&nav) as usize;
    lock(&NAVIGATORS).insert(key, nav);
    key
}

pub(crate) fn navigator(key: usize, what: &str) -> CallResult<Arc<Navigator>> {
    lock(&NAVIGATORS).get(&key).cloned().ok_or_else(|| {
        Failure::argument(format!(
            "{what}: expected a live aeronav_navigator, found {key:#x} (freed, or not returned by aeronav_navigator_new)"
        ))
    })
}

/// Removes the handle; the navigator itself lives on while episodes hold it.
pub(crate) fn remove_navigator(key: usize) -> Option<Arc<Navigator>> {
    let mut registry = lock(&NAVIGATORS);
    let nav = registry.remove(&key);
    release_if_empty(&mut registry);
    nav
}

/// An emptied BTreeMap keeps its root node; dropping it leaves nothing of the library's allocated
/// once every handle is freed, so leak checkers see only what is still in use.
fn release_if_empty<V>(registry: &mut BTreeMap<usize, V>) {
    if registry.is_empty() {
        *registry = BTreeMap::new();
    }
}

pub(crate) fn register_episode(cell: Arc<EpisodeCell>) -> usize {
    let key = Arc::as_ptr(&cell) as usize;
    lock(&EPISODES).insert(key, cell);
    key
}

fn episode_cell(key: usize, what: &str) -> CallResult<Arc<EpisodeCell>> {
    lock(&EPISODES).get(&key).cloned().ok_or_else(|| {
        Failure::argument(format!(
            "{what}: expected a live aeronav_episode, found {key:#x} (freed, or not returned by aeronav_episode_begin)"
        ))
    })
}

/// Runs `body` with exclusive use of the episode, or fails with AERONAV_ERR_BUSY when another
/// thread is inside a call on it, and with AERONAV_ERR_STATE when a panic poisoned it.
pub(crate) fn with_episode<T>(
    key: usize,
    what: &str,
    body: impl FnOnce(&mut EpisodeSlot) -> CallResult<T>,
) -> CallResult<T> {
    let cell = episode_cell(key, what)?;
    let mut slot = match cell.try_lock() {
        Ok(slot) => slot,
        Err(TryLockError::WouldBlock) => {
            return Err(Failure::new(
                AERONAV_ERR_BUSY,
                format!("{what}: another thread is inside a call on this episode (an episode is used by one thread at a time)"),
            ))
        }
        Err(TryLockError::Poisoned(_)) => {
            return Err(Failure::state(format!(
                "{what}: the episode was poisoned by an earlier internal error; free it and begin a new one"
            )))
        }
    };
    if slot.freed {
        return Err(Failure::argument(format!(
            "{what}: the episode was freed during this call"
        )));
    }
    body(&mut slot)
}

/// `with_episode` for reading what the episode recorded, which stays valid even after a panic
/// poisoned the episode: the record only ever grows by a whole step, after that step succeeded,
/// so a panic in the middle of a step leaves the steps before it intact, and a host must be able
/// to read them (what an episode has recorded is never lost).
pub(crate) fn with_episode_record<T>(
    key: usize,
    what: &str,
    body: impl FnOnce(&mut EpisodeSlot) -> CallResult<T>,
) -> CallResult<T> {
    let cell = episode_cell(key, what)?;
    let mut slot = match cell.try_lock() {
        Ok(slot) => slot,
        Err(TryLockError::WouldBlock) => {
            return Err(Failure::new(
                AERONAV_ERR_BUSY,
                format!("{what}: another thread is inside a call on this episode (an episode is used by one thread at a time)"),
            ))
        }
        Err(TryLockError::Poisoned(poisoned)) => poisoned.into_inner(),
    };
    if slot.freed {
        return Err(Failure::argument(format!(
            "{what}: the episode was freed during this call"
        )));
    }
    body(&mut slot)
}

pub(crate) enum FreeOutcome {
    Freed,
    Unknown,
    Busy,
}

/// Frees unless another thread is inside a call on the episode (then nothing changes). The
/// registry lock is held across the check so no caller can look the handle up in between.
pub(crate) fn free_episode(key: usize) -> FreeOutcome {
    let mut registry = lock(&EPISODES);
    let Some(cell) = registry.get(&key).cloned() else {
        return FreeOutcome::Unknown;
    };
    match cell.try_lock() {
        Ok(mut slot) => slot.freed = true,
        Err(TryLockError::WouldBlock) => return FreeOutcome::Busy,
        // A poisoned episode is still freed: that is the only call valid on it.
        Err(TryLockError::Poisoned(poisoned)) => poisoned.into_inner().freed = true,
    }
    registry.remove(&key);
    release_if_empty(&mut registry);
    drop(registry);
    // The episode is dropped here, outside the registry lock, unless a caller that looked it up
    // before the removal still holds it; it then goes when that caller returns.
    drop(cell);
    FreeOutcome::Freed
}
