/*
 * aeronav_plugin.h - the aeronav native plugin ABI, version 1.
 *
 * This header is the source of truth for the ABI; the Rust crate aeronav-plugin-abi mirrors it
 * field for field (a test compiles this header and compares every size and offset).
 *
 * A plugin is a shared library that exports exactly one symbol, AERONAV_PLUGIN_ENTRY_SYMBOL, with
 * the same name in every plugin (modelled on CLAP's clap_entry and on ONNX Runtime's versioned
 * OrtApi struct). It returns a pointer to a constant descriptor that says which ABI version and
 * which struct size the plugin was built against, what kind of plugin it is, and where its
 * functions are.
 *
 * Versioning.
 *   abi_version changes only when a field of an existing struct changes meaning, type or position
 *   (a breaking change); a host refuses any abi_version it was not built for.
 *   Additive changes append fields to aeronav_plugin_descriptor and keep abi_version; struct_size
 *   tells the host how many bytes the plugin's descriptor has. A host reads only the fields it
 *   knows, refuses a struct_size smaller than AERONAV_PLUGIN_DESCRIPTOR_V1_SIZE, and a newer host
 *   treats fields beyond the plugin's struct_size as absent.
 *
 * Memory.
 *   Memory is freed by the side that allocated it. Input tensors (names, shapes, data) belong to
 *   the host and are only borrowed for the duration of one process call. Output tensors (the
 *   array, names, shapes and data) belong to the plugin instance and stay valid until the next
 *   process, reset or destroy call on that same instance. Error strings returned by last_error
 *   belong to the instance, with the same lifetime. The message of a failed create is written into
 *   a buffer owned by the host.
 *
 * Threads.
 *   create may be called from any thread at any time. Calls on one instance must not overlap;
 *   an instance may be moved between threads between calls. Different instances, also of the same
 *   plugin, may be used concurrently from different threads.
 *
 * Failure.
 *   No function aborts the process or unwinds into the host: a plugin catches its own panics and
 *   exceptions at the boundary and reports AERONAV_PLUGIN_ERR_PANIC. Every status other than
 *   AERONAV_PLUGIN_OK comes with a message from last_error (or in create's error buffer).
 *
 * Tensors.
 *   Dense, row-major (C order), native-endian (little-endian on every supported target), with the
 *   data pointer aligned to the element size. byte_len must equal the product of the shape times
 *   the element size; a zero-dimensional tensor (ndim 0) holds one element. data may be NULL
 *   only when byte_len is 0. Strings travel as U8 tensors of UTF-8 bytes without a terminator.
 */
#ifndef AERONAV_PLUGIN_H
#define AERONAV_PLUGIN_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define AERONAV_PLUGIN_ABI_VERSION 1u
#define AERONAV_PLUGIN_ENTRY_SYMBOL "aeronav_plugin_entry"
/* Tensors have at most this many dimensions. */
#define AERONAV_TENSOR_MAX_NDIM 8u

/* Status of every call. Plain integers (not a C enum) so the size is fixed across compilers. */
typedef int32_t aeronav_plugin_status;
/* Success. */
#define AERONAV_PLUGIN_OK 0
/* A null pointer or impossible length where a valid one was required: a bug in the caller. */
#define AERONAV_PLUGIN_ERR_INVALID_ARGUMENT 1
/* The configuration JSON is malformed or a field is missing, of the wrong type or out of range. */
#define AERONAV_PLUGIN_ERR_INVALID_CONFIG 2
/* An input tensor is missing, malformed, of the wrong dtype or shape, or holds a forbidden value. */
#define AERONAV_PLUGIN_ERR_INVALID_INPUT 3
/* The inputs were valid but the plugin could not compute a result. */
#define AERONAV_PLUGIN_ERR_FAILED 4
/* The plugin panicked (or threw); the panic was caught at the boundary. */
#define AERONAV_PLUGIN_ERR_PANIC 5
/* An earlier panic left the instance in an unknown state; only reset or destroy are accepted. */
#define AERONAV_PLUGIN_ERR_POISONED 6

/* What a plugin does; a bundle manifest picks one plugin per kind by id. */
typedef uint32_t aeronav_plugin_kind;
/* Builds the global map R_t from the views seen so far (hstf). */
#define AERONAV_PLUGIN_KIND_MAP_BUILDER 1u
/* Crops map features around past waypoints for spatio-temporal attention (sta). */
#define AERONAV_PLUGIN_KIND_HISTORY_CROPPER 2u
/* Turns head outputs into MOVE / ASK / STOP (pnaq). */
#define AERONAV_PLUGIN_KIND_DECISION 3u
/* Parses, groups and remembers discrete action tokens (action-grouping). */
#define AERONAV_PLUGIN_KIND_ACTION_GROUPING 4u

/* Element type of a tensor. */
typedef uint32_t aeronav_dtype;
#define AERONAV_DTYPE_U8 1u  /* uint8_t */
#define AERONAV_DTYPE_F32 2u /* float */
#define AERONAV_DTYPE_F64 3u /* double */
#define AERONAV_DTYPE_I32 4u /* int32_t */
#define AERONAV_DTYPE_I64 5u /* int64_t */

/* A borrowed view of one named tensor. 40 bytes on 64-bit targets. */
typedef struct aeronav_tensor {
    const char *name;      /* NUL-terminated UTF-8, unique among the tensors of one call */
    aeronav_dtype dtype;   /* one of AERONAV_DTYPE_* */
    uint32_t ndim;         /* 0 ..= AERONAV_TENSOR_MAX_NDIM */
    const int64_t *shape;  /* ndim non-negative extents; may be NULL when ndim is 0 */
    const void *data;      /* row-major elements, aligned to the element size */
    uint64_t byte_len;     /* product(shape) * element size */
} aeronav_tensor;

/* One configured plugin; opaque to the host. */
typedef struct aeronav_plugin_instance aeronav_plugin_instance;

typedef struct aeronav_plugin_descriptor {
    /* AERONAV_PLUGIN_ABI_VERSION as the plugin was compiled. */
    uint32_t abi_version;
    /* sizeof(aeronav_plugin_descriptor) as the plugin was compiled. */
    uint32_t struct_size;
    /* One of AERONAV_PLUGIN_KIND_*. */
    aeronav_plugin_kind kind;
    /* Zero; hosts ignore it. Keeps the pointers below 8-byte aligned on every target. */
    uint32_t reserved0;
    /* Stable identifier, NUL-terminated ASCII, e.g. "aeronav.hstf"; static storage. */
    const char *id;
    /* Plugin version, NUL-terminated, e.g. "0.1.0"; static storage. */
    const char *version;

    /* Creates an instance from a JSON object (UTF-8, config_len bytes, need not be NUL-terminated;
     * config_json may be NULL when config_len is 0, meaning "{}"). On AERONAV_PLUGIN_OK it stores
     * the new instance in *out_instance, which the host must release with destroy. On failure it
     * stores NULL there and writes a NUL-terminated UTF-8 message, truncated on a character
     * boundary to error_buf_len - 1 bytes, into error_buf (owned by the host; may be NULL when
     * error_buf_len is 0). Invalid configuration gives AERONAV_PLUGIN_ERR_INVALID_CONFIG and a
     * message naming the field. */
    aeronav_plugin_status (*create)(const char *config_json, size_t config_len,
                                    aeronav_plugin_instance **out_instance, char *error_buf,
                                    size_t error_buf_len);

    /* Releases the instance and everything it owns, outputs included. NULL is ignored. The
     * instance must not be used afterwards. Never fails. */
    void (*destroy)(aeronav_plugin_instance *instance);

    /* Starts a new episode: forgets all per-episode state and keeps the configuration.
     * Invalidates the previous outputs. Also clears the poisoned state left by a panic. */
    aeronav_plugin_status (*reset)(aeronav_plugin_instance *instance);

    /* Runs one step. inputs points to n_inputs host-owned tensors (may be NULL when n_inputs is 0),
     * borrowed for this call only. On AERONAV_PLUGIN_OK, *outputs and *n_outputs describe the
     * plugin-owned output tensors, valid until the next process, reset or destroy on this instance.
     * On failure *outputs is NULL, *n_outputs is 0 and last_error says what went wrong (a missing
     * or malformed input names the tensor, the expected dtype and shape, and what was found). */
    aeronav_plugin_status (*process)(aeronav_plugin_instance *instance,
                                     const aeronav_tensor *inputs, size_t n_inputs,
                                     const aeronav_tensor **outputs, size_t *n_outputs);

    /* The message of the last failed call on this instance, or "" if the last call succeeded.
     * NUL-terminated UTF-8 owned by the instance, valid until the next call on it. Never returns
     * NULL; for a NULL instance it returns a static message. */
    const char *(*last_error)(const aeronav_plugin_instance *instance);
} aeronav_plugin_descriptor;

/* Size of the version-1 descriptor: hosts refuse descriptors whose struct_size is smaller. */
#define AERONAV_PLUGIN_DESCRIPTOR_V1_SIZE \
    ((uint32_t)(offsetof(aeronav_plugin_descriptor, last_error) + sizeof(void *)))

/* Type of the entry point. */
typedef const aeronav_plugin_descriptor *(*aeronav_plugin_entry_fn)(void);

/* The one symbol every plugin exports. Returns a descriptor in static storage that stays valid
 * while the library is loaded; never NULL for a valid plugin. Safe to call more than once and from
 * any thread; does no other work. */
#if defined(_WIN32)
__declspec(dllexport)
#else
__attribute__((visibility("default")))
#endif
const aeronav_plugin_descriptor *aeronav_plugin_entry(void);

#ifdef __cplusplus
}
#endif

#endif /* AERONAV_PLUGIN_H */
