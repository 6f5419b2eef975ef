//! aeronav's attention operator for the 4-bit decoders, `ai.aeronav.CachedAttention`: one layer's
//! rotary embedding, key/value cache append and grouped-query attention, with the contract of
//! ONNX Runtime's `com.microsoft.GroupQueryAttention` as `models/builder/smollm.py` uses it, so
//! the builder swaps only the node's type.
//!
//! Why: a decoded token's attention is small (about 200 000 multiply-adds in the default decoder
//! after a 150-token prompt), and ONNX Runtime 1.31's kernel spends much of its time around it:
//! it copies the packed input into head-major scratch tensors, rotates in separate passes and
//! hands each head to the thread pool. Here one token's heads run on the calling thread, each in
//! one pass; a prompt's heads run as tasks of the intra-op pool. In alternating rounds in one
//! process the 4-bit decoders decoded a token in up to 6 % less time with it, within the noise in
//! one of three runs (`bench/src/bin/decoder_ab.rs`, `bench/results/session19/attention_ab.txt`).
//!
//! Inputs (in GroupQueryAttention's order; the three it leaves out must be absent):
//! 0. `qkv` f32 [B, S, (H + 2·KV)·D]: each token's queries, keys and values, packed; or as
//!    token rows, [B·S, (H + 2·KV)·D], with B read from `past_key` (the decoder's layers work on
//!    token rows, and two reshape nodes a layer cost a decoded token more than they do);
//! 1. – 2. (absent: keys and values come packed);
//! 3. – 4. `past_key`, `past_value` f32 [B, KV, P, D]: the cache, whose first `kv_len − S`
//!    positions hold the earlier tokens;
//! 5. `seqlens_k` i32 [B]: `kv_len − 1` per row, with `kv_len` the positions after this call;
//! 6. `total_sequence_length` i32 [1] (or a scalar) T: the width of the attention bias;
//! 7. – 8. `cos_cache`, `sin_cache` f32 [positions, D/2]: the rotary tables (half-split layout,
//!    "rotate half", as GroupQueryAttention's `rotary_interleaved = 0`);
//! 9. (absent: positions follow from `seqlens_k`);
//! 10. `attention_bias` f32 [B or 1, 1, S, T]: added to the scaled scores (the padding mask).
//!
//! Attributes `num_heads` H and `kv_num_heads` KV; query head h reads key/value head
//! `h / (H / KV)`. Outputs: `output` f32 [B, S, H·D] ([B·S, H·D] for token rows); `present_key`, `present_value` f32
//! [B, KV, max(P, T), D]. When the caller binds the same buffer as past and present (the
//! generator's cache in place), the new positions are written into it and nothing is copied.
//!
//! Token s of row b sits at position `p = kv_len − S + s`: its query and key are rotated by the
//! tables' row p, and it attends to positions 0 ..= p with scores `q·k / √D + bias`, softmax
//! (an exponential of our own, below), then the values' weighted sum. The arithmetic is plain
//! multiplies and adds in a fixed order, so every instruction set gives the same bits.

use ort::operator::{
    BoxedKernel, ComputeContext, KernelContext, Operator, OperatorInput, OperatorOutput,
};
use ort::value::TensorElementType;

/// The operator's name in a graph (domain `ai.aeronav`, `gguf_kernels::DOMAIN`).
pub const OPERATOR: &str = "CachedAttention";

/// Lanes of a dot product's partial sums: lane j sums the products of elements j, j + 16, ….
const LANES: usize = 16;

pub(crate) struct CachedAttention;

impl Operator for CachedAttention {
    type Kernel<'attr> = BoxedKernel<'attr>;

    fn name(&self) -> &str {
        OPERATOR
    }

    fn inputs(&self) -> impl IntoIterator<Item = OperatorInput> {
        use TensorElementType::{Float32, Int32};
        [
            OperatorInput::required(Float32),
            OperatorInput::optional(Float32),
            OperatorInput::optional(Float32),
            OperatorInput::required(Float32),
            OperatorInput::required(Float32),
            OperatorInput::required(Int32),
            OperatorInput::required(Int32),
            OperatorInput::required(Float32),
            OperatorInput::required(Float32),
            OperatorInput::optional(TensorElementType::Int64),
            OperatorInput::required(Float32),
        ]
    }

    fn outputs(&self) -> impl IntoIterator<Item = OperatorOutput> {
        [
            OperatorOutput::required(TensorElementType::Float32),
            OperatorOutput::required(TensorElementType::Float32),
            OperatorOutput::required(TensorElementType::Float32),
        ]
    }

    fn create_kernel<'attr>(&self, ctx: &KernelContext<'attr>) -> ort::Result<Self::Kernel<'attr>> {
        let heads = |name: &str| match ctx.get::<i64>(name) {
            Some(n) if n > 0 => Ok(n as usize),
            other => Err(op_error(format!(
                "attribute `{name}` is {other:?}: expected a positive number of heads"
            ))),
        };
        let (q_heads, kv_heads) = (heads("num_heads")?, heads("kv_num_heads")?);
        if !q_heads.is_multiple_of(kv_heads) {
            return Err(op_error(format!(
                "`num_heads` {q_heads} is not a multiple of `kv_num_heads` {kv_heads}"
            )));
        }
        Ok(Box::new(move |ctx: &ComputeContext| {
            // A panic (a bug here) becomes the node's error instead of unwinding into ONNX
            // Runtime, which would abort the process.
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                compute(ctx, q_heads, kv_heads)
            }))
            .unwrap_or_else(|_| {
                Err(op_error(
                    "the kernel panicked (a bug in aeronav; the panic message is on stderr)".into(),
                ))
            })
        }))
    }
}

fn op_error(message: String) -> ort::Error {
    ort::Error::new(format!(
        "{}.{OPERATOR}: {message}",
        crate::gguf_kernels::DOMAIN
    ))
}

/// The sizes of one call, checked against each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dims {
    batch: usize,
    seq: usize,
    q_heads: usize,
    kv_heads: usize,
    head: usize,
    /// Positions the past buffers hold (P).
    past: usize,
    /// The attention bias's last axis (T).
    total: usize,
    /// Positions the present buffers hold: max(P, T).
    present: usize,
    /// Rows of the rotary tables.
    positions: usize,
    /// Whether the bias has one row per batch row (else one for all).
    bias_per_row: bool,
    /// Whether `qkv` (and so `output`) came as token rows, [B·S, …].
    token_rows: bool,
}

fn compute(ctx: &ComputeContext, q_heads: usize, kv_heads: usize) -> ort::Result<()> {
    let input = |i: usize, name: &str| {
        ctx.input(i)?
            .ok_or_else(|| op_error(format!("input `{name}` is missing")))
    };
    for (i, name) in [(1, "key"), (2, "value"), (9, "position_ids")] {
        if ctx.input(i)?.is_some() {
            return Err(op_error(format!(
                "input `{name}` is given: this operator takes keys and values packed in `qkv` and positions from `seqlens_k`"
            )));
        }
    }
    let qkv_value = input(0, "qkv")?;
    let (qkv_shape, qkv) = qkv_value.try_extract_tensor::<f32>()?;
    let past_key_value = input(3, "past_key")?;
    let past_value_value = input(4, "past_value")?;
    let (pk_shape, past_key) = past_key_value.try_extract_tensor::<f32>()?;
    let (pv_shape, past_value) = past_value_value.try_extract_tensor::<f32>()?;
    let seqlens_value = input(5, "seqlens_k")?;
    let (_, seqlens) = seqlens_value.try_extract_tensor::<i32>()?;
    let total_value = input(6, "total_sequence_length")?;
    let (_, total) = total_value.try_extract_tensor::<i32>()?;
    let cos_value = input(7, "cos_cache")?;
    let sin_value = input(8, "sin_cache")?;
    let (cos_shape, cos) = cos_value.try_extract_tensor::<f32>()?;
    let (sin_shape, sin) = sin_value.try_extract_tensor::<f32>()?;
    let bias_value = input(10, "attention_bias")?;
    let (bias_shape, bias) = bias_value.try_extract_tensor::<f32>()?;
    let dims = check(
        (q_heads, kv_heads),
        Shapes {
            qkv: qkv_shape,
            past_key: pk_shape,
            past_value: pv_shape,
            seqlens: seqlens.len(),
            total,
            cos: cos_shape,
            sin: sin_shape,
            bias: bias_shape,
        },
    )
    .map_err(op_error)?;
    let lengths = kv_lengths(seqlens, &dims).map_err(op_error)?;
    // The past buffers as addresses only: the present outputs may be the same memory (the
    // cache in place), and a shared and a mutable slice of it must not exist at once.
    let (past_key, past_value) = (
        (past_key.as_ptr(), past_key.len()),
        (past_value.as_ptr(), past_value.len()),
    );
    let width = dims.q_heads * dims.head;
    let out_shape = match dims.token_rows {
        true => vec![dims.batch * dims.seq, width],
        false => vec![dims.batch, dims.seq, width],
    };
    let mut out_value = ctx
        .output(0, out_shape)?
        .ok_or_else(|| op_error("output `output` is missing".into()))?;
    let (_, out) = out_value.try_extract_tensor_mut::<f32>()?;
    let present_shape = [dims.batch, dims.kv_heads, dims.present, dims.head];
    let mut key_value = ctx
        .output(1, present_shape)?
        .ok_or_else(|| op_error("output `present_key` is missing".into()))?;
    let mut value_value = ctx
        .output(2, present_shape)?
        .ok_or_else(|| op_error("output `present_value` is missing".into()))?;
    let (_, present_key) = key_value.try_extract_tensor_mut::<f32>()?;
    let (_, present_value) = value_value.try_extract_tensor_mut::<f32>()?;
    for ((past, len), present, name) in [
        (past_key, &mut *present_key, "key"),
        (past_value, &mut *present_value, "value"),
    ] {
        // SAFETY: `past` is the input's buffer of `len` floats, alive for this call; it is read
        // only when it is not the present buffer, and then the two do not overlap.
        unsafe { carry_past(past, len, present, &dims, &lengths) }
            .map_err(|m| op_error(format!("`past_{name}` and `present_{name}`: {m}")))?;
    }
    let tables = Rotary {
        cos,
        sin,
        half: dims.head / 2,
    };
    let queries = rotate_and_append(qkv, &tables, (present_key, present_value), &dims, &lengths);
    let cache = Cache {
        key: present_key,
        value: present_value,
    };
    let job = Attend {
        queries: &queries,
        cache,
        bias,
        dims,
        lengths: &lengths,
    };
    if dims.seq == 1 {
        // One token: the whole call is a few microseconds, less than handing tasks out.
        for task in 0..dims.batch * dims.q_heads {
            // SAFETY: `out` holds the [B, S, H·D] output (`check` made the sizes agree).
            unsafe { job.run_task(task, out.as_mut_ptr()) };
        }
        return Ok(());
    }
    let out = SharedRows(out.as_mut_ptr());
    let failed = std::sync::atomic::AtomicBool::new(false);
    let tasks = dims.batch * dims.q_heads;
    ctx.par_for(tasks, tasks, |task| {
        let run = || {
            // SAFETY: as above; each task writes only its own head's outputs, and the output
            // outlives `par_for`.
            unsafe { job.run_task(task, out.get()) };
        };
        // The tasks run on ONNX Runtime's threads, which a panic must not unwind.
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)).is_err() {
            failed.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    })?;
    match failed.into_inner() {
        true => Err(op_error(
            "a task panicked (a bug in aeronav; the panic message is on stderr)".into(),
        )),
        false => Ok(()),
    }
}

/// The output's storage, written by the pool's tasks head by head.
struct SharedRows(*mut f32);

// SAFETY: tasks write disjoint elements (each its own head's columns of every token).
unsafe impl Sync for SharedRows {}
unsafe impl Send for SharedRows {}

impl SharedRows {
    /// A method, so that closures capture the wrapper (which is `Sync`), not its pointer.
    fn get(&self) -> *mut f32 {
        self.0
    }
}

/// The input shapes `check` reads.
#[derive(Clone, Copy)]
struct Shapes<'a> {
    qkv: &'a [i64],
    past_key: &'a [i64],
    past_value: &'a [i64],
    seqlens: usize,
    total: &'a [i32],
    cos: &'a [i64],
    sin: &'a [i64],
    bias: &'a [i64],
}

fn check((q_heads, kv_heads): (usize, usize), s: Shapes) -> Result<Dims, String> {
    let positive = |v: &[i64]| v.iter().all(|&d| d > 0);
    let rows_batch = match s.past_key {
        &[b, ..] if b > 0 => b,
        _ => 0,
    };
    let (batch, seq, width, token_rows) = match s.qkv {
        &[b, n, w] if positive(&[b, n, w]) => (b as usize, n as usize, w as usize, false),
        &[r, w] if positive(&[r, w]) && rows_batch > 0 && r % rows_batch == 0 => (
            rows_batch as usize,
            (r / rows_batch) as usize,
            w as usize,
            true,
        ),
        other => {
            return Err(format!(
                "`qkv` is {other:?}: expected f32 [B, S, (H + 2 KV) D], or [B·S, (H + 2 KV) D] \
                 with B the batch of `past_key` ({:?})",
                s.past_key
            ))
        }
    };
    let lanes = q_heads + 2 * kv_heads;
    if !width.is_multiple_of(lanes) || !(width / lanes).is_multiple_of(LANES) {
        return Err(format!(
            "`qkv` has {width} values a token: expected (num_heads {q_heads} + 2 × kv_num_heads {kv_heads}) × D with D a multiple of {LANES}"
        ));
    }
    let head = width / lanes;
    let past = match s.past_key {
        &[b, k, p, d]
            if b as usize == batch && k as usize == kv_heads && p >= 0 && d as usize == head =>
        {
            p as usize
        }
        other => {
            return Err(format!(
                "`past_key` is {other:?}: expected f32 [{batch}, {kv_heads}, P, {head}]"
            ))
        }
    };
    if s.past_value != s.past_key {
        return Err(format!(
            "`past_value` is {:?}: expected the shape of `past_key`, {:?}",
            s.past_value, s.past_key
        ));
    }
    if s.seqlens != batch {
        return Err(format!(
            "`seqlens_k` has {} values: expected one per batch row ({batch})",
            s.seqlens
        ));
    }
    let total = match s.total {
        &[t] if t > 0 => t as usize,
        other => {
            return Err(format!(
                "`total_sequence_length` is {other:?}: expected one positive i32"
            ))
        }
    };
    let table = [s.cos.first().copied().unwrap_or(0), (head / 2) as i64];
    if s.cos != table || s.sin != table || table[0] <= 0 {
        return Err(format!(
            "`cos_cache` is {:?} and `sin_cache` {:?}: expected f32 [positions, {}] each",
            s.cos,
            s.sin,
            head / 2
        ));
    }
    let bias_per_row = match s.bias {
        &[b, 1, n, t]
            if (b as usize == batch || b == 1) && n as usize == seq && t as usize == total =>
        {
            b as usize == batch && batch > 1
        }
        other => {
            let rows = match batch {
                1 => "1".to_string(),
                b => format!("{b} or 1"),
            };
            return Err(format!(
                "`attention_bias` is {other:?}: expected f32 [{rows}, 1, {seq}, {total}]"
            ));
        }
    };
    Ok(Dims {
        batch,
        seq,
        q_heads,
        kv_heads,
        head,
        past,
        total,
        present: past.max(total),
        positions: table[0] as usize,
        bias_per_row,
        token_rows,
    })
}

/// Each row's `kv_len`: `seqlens_k + 1`, at least S (the new tokens), at most T, with the
/// earlier positions within the past buffer and every position within the rotary tables.
fn kv_lengths(seqlens: &[i32], d: &Dims) -> Result<Vec<usize>, String> {
    seqlens
        .iter()
        .enumerate()
        .map(|(b, &s)| {
            let len = s as i64 + 1;
            let past = len - d.seq as i64;
            if past < 0 || len as usize > d.total || past as usize > d.past || len as usize > d.positions {
                return Err(format!(
                    "`seqlens_k`[{b}] is {s}: expected {} – {} (S = {} new tokens after at most P = {} cached ones, within T = {} and the {} rotary positions)",
                    d.seq as i64 - 1,
                    (d.total.min(d.past + d.seq).min(d.positions)) as i64 - 1,
                    d.seq,
                    d.past,
                    d.total,
                    d.positions
                ));
            }
            Ok(len as usize)
        })
        .collect()
}

/// Puts each row's earlier positions into `present` when it is not the past buffer itself, and
/// zeros in the positions no token fills.
///
/// # Safety
/// `past` points to `len` floats that stay valid for the call and are not written meanwhile
/// except through `present`.
unsafe fn carry_past(
    past: *const f32,
    len: usize,
    present: &mut [f32],
    d: &Dims,
    lengths: &[usize],
) -> Result<(), String> {
    if std::ptr::eq(past, present.as_ptr()) {
        if d.present != d.past {
            return Err(format!(
                "the same buffer of {} positions, too short for {} (bind at least T positions)",
                d.past, d.present
            ));
        }
        return Ok(());
    }
    let (p0, p1) = (past as usize, past as usize + len * 4);
    let (q0, q1) = (
        present.as_ptr() as usize,
        present.as_ptr() as usize + present.len() * 4,
    );
    if len > 0 && p0 < q1 && q0 < p1 {
        return Err("overlapping buffers that are not the same".into());
    }
    // SAFETY: the caller's promise; the buffers do not overlap (checked above).
    let past = std::slice::from_raw_parts(past, len);
    let (h, rows_past, rows_present) = (d.head, d.past * d.head, d.present * d.head);
    for (b, &kv_len) in lengths.iter().enumerate() {
        let earlier = kv_len - d.seq;
        for k in 0..d.kv_heads {
            let row = b * d.kv_heads + k;
            let src = &past[row * rows_past..row * rows_past + earlier * h];
            let dst = &mut present[row * rows_present..(row + 1) * rows_present];
            dst[..earlier * h].copy_from_slice(src);
            dst[kv_len * h..].fill(0.0);
        }
    }
    Ok(())
}

struct Rotary<'a> {
    cos: &'a [f32],
    sin: &'a [f32],
    half: usize,
}

impl Rotary<'_> {
    /// `x` rotated by position `p` into `out`: the first and second halves as the real and
    /// imaginary parts, `(x₁ cos − x₂ sin, x₂ cos + x₁ sin)` (GroupQueryAttention's order).
    fn rotate(&self, x: &[f32], p: usize, out: &mut [f32]) {
        let h = self.half;
        let (cos, sin) = (&self.cos[p * h..(p + 1) * h], &self.sin[p * h..(p + 1) * h]);
        let (first, second) = out.split_at_mut(h);
        for i in 0..h {
            let (a, b) = (x[i], x[i + h]);
            first[i] = a * cos[i] - b * sin[i];
            second[i] = b * cos[i] + a * sin[i];
        }
    }
}

/// Rotates each new token's queries (returned, [B, S, H, D]) and keys, and writes the keys and
/// values into the present buffers at the tokens' positions.
fn rotate_and_append(
    qkv: &[f32],
    tables: &Rotary,
    (key, value): (&mut [f32], &mut [f32]),
    d: &Dims,
    lengths: &[usize],
) -> Vec<f32> {
    let h = d.head;
    let width = (d.q_heads + 2 * d.kv_heads) * h;
    let mut queries = vec![0.0f32; d.batch * d.seq * d.q_heads * h];
    for (b, &kv_len) in lengths.iter().enumerate() {
        for s in 0..d.seq {
            let p = kv_len - d.seq + s;
            let token = &qkv[(b * d.seq + s) * width..(b * d.seq + s + 1) * width];
            let q_out = &mut queries[(b * d.seq + s) * d.q_heads * h..][..d.q_heads * h];
            for (q, out) in token[..d.q_heads * h]
                .chunks_exact(h)
                .zip(q_out.chunks_exact_mut(h))
            {
                tables.rotate(q, p, out);
            }
            let (keys, values) = token[d.q_heads * h..].split_at(d.kv_heads * h);
            for k in 0..d.kv_heads {
                let at = ((b * d.kv_heads + k) * d.present + p) * h;
                tables.rotate(&keys[k * h..(k + 1) * h], p, &mut key[at..at + h]);
                value[at..at + h].copy_from_slice(&values[k * h..(k + 1) * h]);
            }
        }
    }
    queries
}

#[derive(Clone, Copy)]
struct Cache<'a> {
    key: &'a [f32],
    value: &'a [f32],
}

struct Attend<'a> {
    queries: &'a [f32],
    cache: Cache<'a>,
    bias: &'a [f32],
    dims: Dims,
    lengths: &'a [usize],
}

impl Attend<'_> {
    /// Task `b · H + h`: head h of row b, every new token; writes those tokens' outputs of
    /// that head only.
    ///
    /// # Safety
    /// `out` is the [B, S, H·D] output, which nothing else reads or writes at these elements.
    unsafe fn run_task(&self, task: usize, out: *mut f32) {
        let d = &self.dims;
        let (b, q_head) = (task / d.q_heads, task % d.q_heads);
        let kv_head = q_head / (d.q_heads / d.kv_heads);
        let h = d.head;
        let kv_len = self.lengths[b];
        let at = (b * d.kv_heads + kv_head) * d.present * h;
        let keys = &self.cache.key[at..at + kv_len * h];
        let values = &self.cache.value[at..at + kv_len * h];
        let bias_row = if d.bias_per_row { b } else { 0 };
        SCORES.with_borrow_mut(|scores| {
            for s in 0..d.seq {
                let visible = kv_len - d.seq + s + 1;
                let token = b * d.seq + s;
                let q = &self.queries[(token * d.q_heads + q_head) * h..][..h];
                let bias = &self.bias[(bias_row * d.seq + s) * d.total..][..visible];
                // SAFETY: this token's head is within the output and this task's alone.
                let o =
                    std::slice::from_raw_parts_mut(out.add((token * d.q_heads + q_head) * h), h);
                kernel()(
                    q,
                    &keys[..visible * h],
                    &values[..visible * h],
                    bias,
                    scores,
                    o,
                );
            }
        });
    }
}

thread_local! {
    /// One head's scores, kept between calls so that a token allocates nothing.
    static SCORES: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

type AttendFn = fn(&[f32], &[f32], &[f32], &[f32], &mut Vec<f32>, &mut [f32]);

/// `attend` compiled for the widest vector unit this CPU has (the same operations, so the same
/// bits: nothing here is reassociated or fused).
fn kernel() -> AttendFn {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return |q, k, v, bias, scores, out| {
                // SAFETY: the CPU has AVX-512 F.
                unsafe { attend_avx512(q, k, v, bias, scores, out) }
            };
        }
        if std::is_x86_feature_detected!("avx2") {
            return |q, k, v, bias, scores, out| {
                // SAFETY: the CPU has AVX2.
                unsafe { attend_avx2(q, k, v, bias, scores, out) }
            };
        }
    }
    attend
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn attend_avx512(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    bias: &[f32],
    scores: &mut Vec<f32>,
    out: &mut [f32],
) {
    attend_with(
        q,
        k,
        v,
        bias,
        scores,
        out,
        |a, b| dot_avx512(a, b),
        |s, i, v, o| weighted_sum_avx512(s, i, v, o),
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn attend_avx2(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    bias: &[f32],
    scores: &mut Vec<f32>,
    out: &mut [f32],
) {
    attend_with(
        q,
        k,
        v,
        bias,
        scores,
        out,
        |a, b| dot_avx2(a, b),
        weighted_sum,
    )
}

/// `dot` in AVX-512: the 16 lanes are one register (the same operations, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn dot_avx512(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = _mm512_setzero_ps();
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        // SAFETY: each chunk holds 16 floats.
        let (x, y) = unsafe { (_mm512_loadu_ps(x.as_ptr()), _mm512_loadu_ps(y.as_ptr())) };
        acc = _mm512_add_ps(acc, _mm512_mul_ps(x, y));
    }
    let high = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(acc)));
    fold_eight(_mm256_add_ps(_mm512_castps512_ps256(acc), high))
}

/// `dot` in AVX2: lanes 0 – 7 and 8 – 15 in two registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let (mut low, mut high) = (_mm256_setzero_ps(), _mm256_setzero_ps());
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        let (x, y) = (x.as_ptr(), y.as_ptr());
        // SAFETY: each chunk holds 16 floats.
        unsafe {
            low = _mm256_add_ps(low, _mm256_mul_ps(_mm256_loadu_ps(x), _mm256_loadu_ps(y)));
            high = _mm256_add_ps(
                high,
                _mm256_mul_ps(_mm256_loadu_ps(x.add(8)), _mm256_loadu_ps(y.add(8))),
            );
        }
    }
    fold_eight(_mm256_add_ps(low, high))
}

/// `fold_lanes` after its first step: lane j + 4 into j, then j + 2, then j + 1.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
fn fold_eight(half: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let quarter = _mm_add_ps(
        _mm256_castps256_ps128(half),
        _mm256_extractf128_ps::<1>(half),
    );
    let pairs = _mm_add_ps(quarter, _mm_movehl_ps(quarter, quarter));
    _mm_cvtss_f32(_mm_add_ss(pairs, _mm_shuffle_ps::<1>(pairs, pairs)))
}

/// One query against `bias.len()` cached positions: `out = softmax(q·k / √D + bias) · v`.
#[inline(always)]
fn attend(q: &[f32], k: &[f32], v: &[f32], bias: &[f32], scores: &mut Vec<f32>, out: &mut [f32]) {
    attend_with(q, k, v, bias, scores, out, dot, weighted_sum)
}

/// `attend` with the dot product `dot` and the values' sum `weigh` (each of the same bits as
/// the portable one).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend_with(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    bias: &[f32],
    scores: &mut Vec<f32>,
    out: &mut [f32],
    dot: impl Fn(&[f32], &[f32]) -> f32,
    weigh: impl Fn(&[f32], f32, &[f32], &mut [f32]),
) {
    let h = q.len();
    let scale = 1.0 / (h as f32).sqrt();
    // A `for` loop: `extend` with an iterator was compiled apart from this function, without
    // its target features.
    scores.resize(bias.len(), 0.0);
    for ((score, key), &b) in scores.iter_mut().zip(k.chunks_exact(h)).zip(bias) {
        *score = dot(q, key) * scale + b;
    }
    let max = scores
        .iter()
        .fold(f32::NEG_INFINITY, |m, &s| if s > m { s } else { m });
    for s in scores.iter_mut() {
        *s = exp_nonpositive(*s - max);
    }
    let inverse = 1.0 / lane_sum(scores);
    weigh(scores, inverse, v, out);
}

/// `out[j] = Σ_t (scores[t] · inverse) · v[t, j]`, the sum over t in order from 0 (each `out[j]`
/// alone: any vector width gives the same bits).
#[inline(always)]
fn weighted_sum(scores: &[f32], inverse: f32, v: &[f32], out: &mut [f32]) {
    let h = out.len();
    out.fill(0.0);
    for (value, &w) in v.chunks_exact(h).zip(scores) {
        let w = w * inverse;
        for (o, &x) in out.iter_mut().zip(value) {
            *o += w * x;
        }
    }
}

/// `weighted_sum` in AVX-512, four registers of `out` at a time held in registers over all t
/// (`out.len()` a multiple of 16, as `check` requires).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn weighted_sum_avx512(scores: &[f32], inverse: f32, v: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let h = out.len();
    let mut first = 0;
    while first < h {
        let width = (h - first).min(4 * LANES) / LANES;
        let mut acc = [_mm512_setzero_ps(); 4];
        for (t, &s) in scores.iter().enumerate() {
            let w = _mm512_set1_ps(s * inverse);
            let row = &v[t * h + first..t * h + first + width * LANES];
            for (a, chunk) in acc.iter_mut().zip(row.chunks_exact(LANES)) {
                // SAFETY: the chunk holds 16 floats.
                let x = unsafe { _mm512_loadu_ps(chunk.as_ptr()) };
                *a = _mm512_add_ps(*a, _mm512_mul_ps(w, x));
            }
        }
        let dst = &mut out[first..first + width * LANES];
        for (a, chunk) in acc.iter().zip(dst.chunks_exact_mut(LANES)) {
            // SAFETY: the chunk holds 16 floats.
            unsafe { _mm512_storeu_ps(chunk.as_mut_ptr(), *a) };
        }
        first += width * LANES;
    }
}

/// `Σ a·b` (`a.len()` a multiple of `LANES`) in `LANES` partial sums, then `fold_lanes`.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        for j in 0..LANES {
            acc[j] += x[j] * y[j];
        }
    }
    fold_lanes(acc)
}

/// `Σ x` in `LANES` partial sums (lane j: elements j, j + 16, …; the rest into lanes 0, 1, …),
/// then `fold_lanes`: a fixed order, whatever the vector width.
#[inline(always)]
fn lane_sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for j in 0..LANES {
            acc[j] += c[j];
        }
    }
    for (a, r) in acc.iter_mut().zip(rest) {
        *a += r;
    }
    fold_lanes(acc)
}

/// The lanes added pairwise: lane j + 8 into j, then j + 4, j + 2, j + 1.
#[inline(always)]
fn fold_lanes(mut acc: [f32; LANES]) -> f32 {
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for j in 0..width {
            acc[j] += acc[j + width];
        }
    }
    acc[0]
}

/// `e^x` for `x ≤ 0` (a score minus the row's maximum) within about 2 ulp, in plain arithmetic
/// that vectorises: `x = n ln 2 + r` with |r| ≤ ln 2 / 2, a degree-6 polynomial for `e^r`, and
/// `2^n` from the exponent bits. Below −87 the result is 0 (it would be a subnormal); NaN stays
/// NaN.
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 in two parts, the first with few enough bits that n · LN2_HIGH is exact.
    const LN2_HIGH: f32 = 0.693_359_4;
    const LN2_LOW: f32 = -2.121_944_4e-4;
    // Adding and taking away 1.5 · 2^23 rounds to the nearest integer.
    const ROUNDER: f32 = 12_582_912.0;
    let low = x < -87.0;
    let x = if low { -87.0 } else { x };
    let n = (x * LOG2_E + ROUNDER) - ROUNDER;
    let r = (x - n * LN2_HIGH) - n * LN2_LOW;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits((((n as i32) + 127) as u32) << 23);
    if low {
        0.0
    } else {
        p * scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exponential_is_within_two_ulp_and_keeps_nan() {
        let mut worst = 0.0f64;
        let mut x = 0.0f32;
        while x > -87.0 {
            let want = (x as f64).exp();
            let got = exp_nonpositive(x) as f64;
            worst = worst.max(((got - want) / want).abs());
            x -= 0.000_37;
        }
        assert!(worst < 4.0 * f32::EPSILON as f64, "relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-100.0), 0.0);
        assert!(exp_nonpositive(f32::NAN).is_nan());
    }

    /// Attention from its definition in f64: rotary, causal scores with the bias, softmax.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        qkv: &[f32],
        (pk, pv): (&[f32], &[f32]),
        kv_len: usize,
        d: &Dims,
        (cos, sin): (&[f32], &[f32]),
        bias: &[f32],
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        assert_eq!(d.batch, 1);
        let h = d.head;
        let half = h / 2;
        let width = (d.q_heads + 2 * d.kv_heads) * h;
        let rot = |x: &[f32], p: usize| -> Vec<f64> {
            let mut o = vec![0.0; h];
            for i in 0..half {
                let (c, s) = (cos[p * half + i] as f64, sin[p * half + i] as f64);
                o[i] = x[i] as f64 * c - x[i + half] as f64 * s;
                o[i + half] = x[i + half] as f64 * c + x[i] as f64 * s;
            }
            o
        };
        let earlier = kv_len - d.seq;
        let mut keys = vec![vec![vec![0.0f64; h]; kv_len]; d.kv_heads];
        let mut values = keys.clone();
        for k in 0..d.kv_heads {
            for t in 0..earlier {
                for j in 0..h {
                    keys[k][t][j] = pk[(k * d.past + t) * h + j] as f64;
                    values[k][t][j] = pv[(k * d.past + t) * h + j] as f64;
                }
            }
            for s in 0..d.seq {
                let token = &qkv[s * width..(s + 1) * width];
                let at = d.q_heads * h + k * h;
                keys[k][earlier + s] = rot(&token[at..at + h], earlier + s);
                let at = (d.q_heads + d.kv_heads) * h + k * h;
                values[k][earlier + s] = token[at..at + h].iter().map(|&x| x as f64).collect();
            }
        }
        let mut out = vec![0.0; d.seq * d.q_heads * h];
        for s in 0..d.seq {
            let p = earlier + s;
            for qh in 0..d.q_heads {
                let kh = qh / (d.q_heads / d.kv_heads);
                let q = rot(&qkv[s * width + qh * h..s * width + (qh + 1) * h], p);
                let scores: Vec<f64> = (0..=p)
                    .map(|t| {
                        let dot: f64 = (0..h).map(|j| q[j] * keys[kh][t][j]).sum();
                        dot / (h as f64).sqrt() + bias[s * d.total + t] as f64
                    })
                    .collect();
                let max = scores.iter().cloned().fold(f64::MIN, f64::max);
                let e: Vec<f64> = scores.iter().map(|x| (x - max).exp()).collect();
                let sum: f64 = e.iter().sum();
                for j in 0..h {
                    out[(s * d.q_heads + qh) * h + j] =
                        (0..=p).map(|t| e[t] / sum * values[kh][t][j]).sum();
                }
            }
        }
        let flat = |c: &Vec<Vec<Vec<f64>>>| {
            let mut v = vec![0.0; d.kv_heads * d.present * h];
            for (k, rows) in c.iter().enumerate() {
                for (t, row) in rows.iter().enumerate() {
                    v[(k * d.present + t) * h..][..h].copy_from_slice(row);
                }
            }
            v
        };
        (out, flat(&keys), flat(&values))
    }

    fn numbers(n: usize, seed: u32) -> Vec<f32> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                (state % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    /// The computation `compute` runs, on slices: prompts and single tokens after a cache, with
    /// two query heads per key head, a masked position, and the cache carried over or in place.
    #[test]
    fn attention_matches_its_definition_for_prompts_and_tokens() {
        let (q_heads, kv_heads, h) = (6, 2, 32);
        let positions = 40;
        let angles: Vec<f64> = (0..positions * h / 2)
            .map(|i| (i / (h / 2)) as f64 / 10f64.powf((i % (h / 2)) as f64 / 8.0))
            .collect();
        let cos: Vec<f32> = angles.iter().map(|a| a.cos() as f32).collect();
        let sin: Vec<f32> = angles.iter().map(|a| a.sin() as f32).collect();
        for (seq, earlier, past, in_place) in [
            (5, 0, 0, false),
            (1, 7, 7, false),
            (3, 4, 4, false),
            (1, 9, 16, true),
            (4, 6, 16, true),
        ] {
            let kv_len = earlier + seq;
            let total = if in_place { past } else { kv_len };
            let width = (q_heads + 2 * kv_heads) * h;
            let shapes = Shapes {
                qkv: &[1, seq as i64, width as i64],
                past_key: &[1, kv_heads as i64, past as i64, h as i64],
                past_value: &[1, kv_heads as i64, past as i64, h as i64],
                seqlens: 1,
                total: &[total as i32],
                cos: &[positions as i64, (h / 2) as i64],
                sin: &[positions as i64, (h / 2) as i64],
                bias: &[1, 1, seq as i64, total as i64],
            };
            let d = check((q_heads, kv_heads), shapes).unwrap();
            let lengths = kv_lengths(&[kv_len as i32 - 1], &d).unwrap();
            let qkv = numbers(seq * width, 7 + seq as u32);
            let pk = numbers(kv_heads * past * h, 11);
            let pv = numbers(kv_heads * past * h, 13);
            let mut bias = vec![0.0f32; seq * total];
            bias[1] = f32::MIN; // position 1 masked for the first token (padding)
            let (want, want_k, want_v) =
                reference(&qkv, (&pk, &pv), kv_len, &d, (&cos, &sin), &bias);
            let (mut key, mut value) = match in_place {
                true => (pk.clone(), pv.clone()),
                false => (
                    vec![9.0; kv_heads * d.present * h],
                    vec![9.0; kv_heads * d.present * h],
                ),
            };
            if !in_place {
                for (past, present) in [(&pk, &mut key), (&pv, &mut value)] {
                    unsafe { carry_past(past.as_ptr(), past.len(), present, &d, &lengths) }
                        .unwrap();
                }
            } else {
                for present in [&mut key, &mut value] {
                    let (ptr, len) = (present.as_ptr(), present.len());
                    unsafe { carry_past(ptr, len, present, &d, &lengths) }.unwrap();
                }
            }
            let tables = Rotary {
                cos: &cos,
                sin: &sin,
                half: h / 2,
            };
            let queries = rotate_and_append(&qkv, &tables, (&mut key, &mut value), &d, &lengths);
            let job = Attend {
                queries: &queries,
                cache: Cache {
                    key: &key,
                    value: &value,
                },
                bias: &bias,
                dims: d,
                lengths: &lengths,
            };
            let mut out = vec![0.0f32; seq * q_heads * h];
            for task in 0..q_heads {
                unsafe { job.run_task(task, out.as_mut_ptr()) };
            }
            let case = format!("S {seq} after {earlier}, P {past}, in place {in_place}");
            for (i, (g, w)) in out.iter().zip(&want).enumerate() {
                assert!(
                    (*g as f64 - w).abs() < 2e-5,
                    "{case}: output {i}: {g} against {w}"
                );
            }
            for (name, got, want) in [("key", &key, &want_k), ("value", &value, &want_v)] {
                for t in 0..kv_len {
                    for k in 0..kv_heads {
                        for j in 0..h {
                            let i = (k * d.present + t) * h + j;
                            assert!((got[i] as f64 - want[i]).abs() < 1e-6, "{case}: {name} {i}");
                        }
                    }
                }
            }
            if !in_place {
                assert!(
                    key[kv_len * h..d.present * h].iter().all(|&x| x == 0.0),
                    "{case}"
                );
            }
            // This CPU's widest kernel computes the portable form's bits (first token, head 0).
            let visible = earlier + 1;
            let (k, v) = (&key[..visible * h], &value[..visible * h]);
            let (mut fast, mut plain) = (vec![0.0; h], vec![0.0; h]);
            kernel()(
                &queries[..h],
                k,
                v,
                &bias[..visible],
                &mut Vec::new(),
                &mut fast,
            );
            attend(
                &queries[..h],
                k,
                v,
                &bias[..visible],
                &mut Vec::new(),
                &mut plain,
            );
            assert_eq!(fast, plain, "{case}");
        }
    }

    #[test]
    fn shapes_that_do_not_fit_are_named() {
        let ok = Shapes {
            qkv: &[1, 2, 10 * 32],
            past_key: &[1, 2, 4, 32],
            past_value: &[1, 2, 4, 32],
            seqlens: 1,
            total: &[6],
            cos: &[16, 16],
            sin: &[16, 16],
            bias: &[1, 1, 2, 6],
        };
        let d = check((6, 2), ok).unwrap();
        assert_eq!((d.head, d.present, d.positions), (32, 6, 16));
        assert!(!d.token_rows);
        // The same as token rows: B from `past_key`, S from the rows.
        let rows = Shapes {
            qkv: &[4, 10 * 32],
            past_key: &[2, 2, 4, 32],
            past_value: &[2, 2, 4, 32],
            seqlens: 2,
            bias: &[2, 1, 2, 6],
            ..ok
        };
        let r = check((6, 2), rows).unwrap();
        assert_eq!((r.batch, r.seq, r.head, r.token_rows), (2, 2, 32, true));
        let e = check(
            (6, 2),
            Shapes {
                qkv: &[3, 10 * 32],
                ..rows
            },
        )
        .unwrap_err();
        assert!(
            e.contains("`qkv` is [3, 320]") && e.contains("[B·S, (H + 2 KV) D]"),
            "{e}"
        );
        let e = check(
            (6, 2),
            Shapes {
                qkv: &[1, 2, 100],
                ..ok
            },
        )
        .unwrap_err();
        assert!(e.contains("`qkv`") && e.contains("num_heads 6"), "{e}");
        let e = check(
            (6, 2),
            Shapes {
                past_value: &[1, 2, 5, 32],
                ..ok
            },
        )
        .unwrap_err();
        assert!(e.contains("`past_value`"), "{e}");
        let e = check(
            (6, 2),
            Shapes {
                bias: &[1, 1, 2, 5],
                ..ok
            },
        )
        .unwrap_err();
        assert!(
            e.contains("`attention_bias`") && e.contains("f32 [1, 1, 2, 6]"),
            "{e}"
        );
        let e = check(
            (6, 2),
            Shapes {
                cos: &[16, 8],
                ..ok
            },
        )
        .unwrap_err();
        assert!(e.contains("`cos_cache`"), "{e}");
        let e = kv_lengths(&[9], &d).unwrap_err();
        assert!(e.contains("`seqlens_k`[0] is 9"), "{e}");
        assert_eq!(kv_lengths(&[5], &d).unwrap(), vec![6]);
    }
}
