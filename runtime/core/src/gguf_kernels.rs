//! aeronav's kernels for linear layers in GGUF's block formats, registered with ONNX Runtime as the
//! custom operators `ai.aeronav.MatMulQ4_1` (4-bit, the decoder's layers) and
//! `ai.aeronav.MatMulQ8_0` (8-bit, the decoder's tied token embedding as its output layer).
//!
//! ONNX Runtime 1.31's `MatMulNBits` with fp32 activations dequantises its weights before every
//! product, so one decoded token costs several times the time it takes to read the weights, and
//! Q4_1's per-block minimum needs an extra correction around it (models/BUILDER.md, "q4_aeronav
//! variant"). These kernels compute the blocks directly:
//! - Q4_1: `y[r, n] = Σ_b d[n,b] · Σ_j q[n,b,j] · x[r, 32b + j] + m[n,b] · Σ_j x[r, 32b + j]`.
//!   Inputs: `x` f32 `[..., K]`; `codes` u8 `[N, K/32, 16]`, where byte `j` of a block holds
//!   code `j` in its low nibble and code `j + 16` in its high one; `scale_min` f32
//!   `[N, K/32, 2]`, each block's `d` and `m`.
//! - Q8_0: `y[r, n] = Σ_b d[n,b] · Σ_j q[n,b,j] · x[r, 32b + j]`, with `q` signed. Inputs: `x` f32
//!   `[..., K]`; `codes` i8 `[N, K/32, 32]`, GGUF's order; `scales` f32 `[N, K/32]`.
//!
//! Output: f32 `[..., N]`.
//!
//! `MatMulQ4_1` takes a string attribute `activations`: `"f32"` (or none) multiplies `x` as it
//! is; `"q8_1"` multiplies `x'` instead, each block of 32 inputs rounded to 8-bit codes with one
//! f32 scale (`Q8Rows`, llama.cpp's companion format of Q4_1). One token's products are then exact
//! integer dot products of the codes, scaled per block: in AVX2 that reads and multiplies 32 codes
//! in a few instructions where converting them to floats took several times as many, which made
//! the decoder's layers about twice as fast on one token (`tests::kernel_times`).
//!
//! `MatMulQ4_1` also takes a string attribute `epilogue`: `"none"` (or none) writes the products;
//! `"swiglu"` takes the N rows as a gate layer's N/2 over an up layer's and writes
//! `silu(gate) · up`, `[..., N/2]` (a feed-forward's activation inside the product, `Epilogue`).
//!
//! One token's products (one input row) use fused multiply-adds in a fixed order, in AVX-512 (F,
//! BW, VL and VNNI, module `avx512`) or AVX2 + FMA where the CPU has them and in portable code
//! (`f32::mul_add`) on other architectures: all give the same bits. On x86 without AVX2 and FMA, where `mul_add` is done in software, the portable
//! order runs with separate multiplies and adds instead, which rounds differently (and multiplies
//! `x'` as floats under `"q8_1"`). Several rows (a prompt) go through a dequantised f32 matrix
//! product of `x` or `x'`, whose order is the matrix library's.

use ort::operator::{
    BoxedKernel, ComputeContext, KernelContext, Operator, OperatorDomain, OperatorInput,
    OperatorOutput,
};
use ort::value::TensorElementType;

#[cfg(target_arch = "x86_64")]
mod avx512;

/// The operators' domain in a graph.
pub const DOMAIN: &str = "ai.aeronav";
/// Weights per block, in both formats.
pub const BLOCK: usize = 32;
/// Lanes of the accumulators (two AVX2 registers): lane `j` sums the products of codes `j` and
/// `j + 16` of every block.
const LANES: usize = 16;

/// A GGUF block format with an operator here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// 4-bit codes with a scale and a minimum per block.
    Q4_1,
    /// Signed 8-bit codes with a scale per block.
    Q8_0,
}

impl Format {
    /// The operator's name in a graph.
    pub const fn operator(self) -> &'static str {
        match self {
            Format::Q4_1 => "MatMulQ4_1",
            Format::Q8_0 => "MatMulQ8_0",
        }
    }

    /// Bytes of codes per block.
    const fn code_bytes(self) -> usize {
        match self {
            Format::Q4_1 => BLOCK / 2,
            Format::Q8_0 => BLOCK,
        }
    }

    /// Floats of the third input per block: `d` and `m`, or `d`.
    const fn scales(self) -> usize {
        match self {
            Format::Q4_1 => 2,
            Format::Q8_0 => 1,
        }
    }

    const fn code_type(self) -> TensorElementType {
        match self {
            Format::Q4_1 => TensorElementType::Uint8,
            Format::Q8_0 => TensorElementType::Int8,
        }
    }

    /// The third input's name.
    const fn scales_name(self) -> &'static str {
        match self {
            Format::Q4_1 => "scale_min",
            Format::Q8_0 => "scales",
        }
    }

    /// Codes `j` and `j + 16` of a block, for `j < 16`.
    #[inline(always)]
    fn code_pair(self, block: &[u8], j: usize) -> (f32, f32) {
        match self {
            Format::Q4_1 => ((block[j] & 0x0f) as f32, (block[j] >> 4) as f32),
            Format::Q8_0 => (block[j] as i8 as f32, block[j + LANES] as i8 as f32),
        }
    }
}
/// Output columns one task of the intra-op pool computes for one token: small tasks keep the two
/// threads equally busy.
const COLUMNS_PER_TOKEN_TASK: usize = 64;
/// Tasks for several input rows: each packs the rows for its matrix product, so there are few.
const PROMPT_TASKS: usize = 4;

thread_local! {
    /// Each pool thread's output part, dequantised weights and (with the SwiGLU epilogue) the
    /// up half's part, kept between calls so that a prompt's megabytes are not mapped anew for
    /// every layer.
    static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>, Vec<f32>)> = const {
        std::cell::RefCell::new((Vec::new(), Vec::new(), Vec::new()))
    };
}

/// The domain to add to a session, with every operator of aeronav's (these two and
/// `attention::CachedAttention`): the graphs that use them need it, the others ignore it.
pub(crate) fn domain() -> ort::Result<OperatorDomain> {
    OperatorDomain::new(DOMAIN)?
        .add(BlockMatMul(Format::Q4_1))?
        .add(BlockMatMul(Format::Q8_0))?
        .add(crate::attention::CachedAttention)
}

/// Whether a session with the domain has been created in this process.
static REGISTERED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static FIRST_REGISTRATION: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Creates a session whose options hold the domain. ONNX Runtime enters a session's custom
/// domains in a process-wide table with a check followed by an unguarded insert, so sessions
/// created at once before the domain is there can fail ("already exist") or race on the table:
/// until one has been created, they are created one at a time.
pub(crate) fn registering<T, E>(create: impl FnOnce() -> Result<T, E>) -> Result<T, E> {
    use std::sync::atomic::Ordering;
    if REGISTERED.load(Ordering::Acquire) {
        return create();
    }
    let _alone = FIRST_REGISTRATION
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let created = create();
    if created.is_ok() {
        REGISTERED.store(true, Ordering::Release);
    }
    created
}

/// The operator of one format.
struct BlockMatMul(Format);

impl Operator for BlockMatMul {
    type Kernel<'attr> = BoxedKernel<'attr>;

    fn name(&self) -> &str {
        self.0.operator()
    }

    fn inputs(&self) -> impl IntoIterator<Item = OperatorInput> {
        [
            OperatorInput::required(TensorElementType::Float32),
            OperatorInput::required(self.0.code_type()),
            OperatorInput::required(TensorElementType::Float32),
            // `skip` and `gamma`, for the "skip_rms_norm" prologue only.
            OperatorInput::optional(TensorElementType::Float32),
            OperatorInput::optional(TensorElementType::Float32),
        ]
    }

    fn outputs(&self) -> impl IntoIterator<Item = OperatorOutput> {
        [
            OperatorOutput::required(TensorElementType::Float32),
            // `sum`, x + skip, for the "skip_rms_norm" prologue only.
            OperatorOutput::optional(TensorElementType::Float32),
        ]
    }

    fn create_kernel<'attr>(&self, ctx: &KernelContext<'attr>) -> ort::Result<Self::Kernel<'attr>> {
        let format = self.0;
        let error = |m: String| ort::Error::new(format!("{DOMAIN}.{}: {m}", format.operator()));
        let value = ctx.get::<String>("activations");
        let activations = Activations::parse(format, value.as_deref()).map_err(error)?;
        let value = ctx.get::<String>("epilogue");
        let epilogue = Epilogue::parse(format, value.as_deref()).map_err(error)?;
        let value = ctx.get::<String>("prologue");
        let prologue =
            Prologue::parse(format, value.as_deref(), ctx.get::<f32>("epsilon")).map_err(error)?;
        let (inputs, outputs) = (ctx.inputs()?.len(), ctx.outputs()?.len());
        prologue.check_arity(inputs, outputs).map_err(error)?;
        let layer = Layer {
            format,
            activations,
            epilogue,
            prologue,
        };
        Ok(Box::new(move |ctx: &ComputeContext| compute(ctx, layer)))
    }
}

/// One node's operator and attributes.
#[derive(Debug, Clone, Copy)]
struct Layer {
    format: Format,
    activations: Activations,
    epilogue: Epilogue,
    prologue: Prologue,
}

/// The kernel's entry: a panic (a bug here) becomes the node's error instead of unwinding into
/// ONNX Runtime, which would abort the process.
fn compute(ctx: &ComputeContext, layer: Layer) -> ort::Result<()> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| compute_checked(ctx, layer)))
        .unwrap_or_else(|_| Err(panicked(layer.format)))
}

fn panicked(format: Format) -> ort::Error {
    ort::Error::new(format!(
        "{DOMAIN}.{}: the kernel panicked (a bug in aeronav; the panic message is on stderr)",
        format.operator()
    ))
}

fn compute_checked(ctx: &ComputeContext, layer: Layer) -> ort::Result<()> {
    let Layer {
        format,
        activations,
        epilogue,
        prologue,
    } = layer;
    let op = format.operator();
    let input = |i: usize, name: &str| {
        ctx.input(i)?
            .ok_or_else(|| ort::Error::new(format!("{DOMAIN}.{op}: input `{name}` is missing")))
    };
    let (x_input, codes_input, sm_input) = (
        input(0, "x")?,
        input(1, "codes")?,
        input(2, format.scales_name())?,
    );
    let (x_shape, x) = x_input.try_extract_tensor::<f32>()?;
    let (c_shape, codes) = match format {
        Format::Q4_1 => codes_input.try_extract_tensor::<u8>()?,
        Format::Q8_0 => {
            let (shape, codes) = codes_input.try_extract_tensor::<i8>()?;
            // SAFETY: i8 and u8 have the same size and alignment; the bytes are read back as
            // i8 (`Format::code_pair`, `dot_pair_avx2`).
            let bytes = unsafe { std::slice::from_raw_parts(codes.as_ptr().cast(), codes.len()) };
            (shape, bytes)
        }
    };
    let (s_shape, scale_min) = sm_input.try_extract_tensor::<f32>()?;
    let shape = Shapes::check(format, x_shape, c_shape, s_shape)
        .map_err(|m| ort::Error::new(format!("{DOMAIN}.{op}: {m}")))?;
    let width = epilogue
        .output_width(shape.n)
        .map_err(|m| ort::Error::new(format!("{DOMAIN}.{op}: {m}")))?;
    let mut out_shape = x_shape.to_vec();
    *out_shape.last_mut().expect("x has a last axis (checked)") = width as i64;
    let mut y_value = ctx
        .output(0, out_shape)?
        .ok_or_else(|| ort::Error::new(format!("{DOMAIN}.{op}: output `y` is missing")))?;
    let (_, y) = y_value.try_extract_tensor_mut::<f32>()?;
    if shape.m == 0 {
        return Ok(()); // no rows, an empty output
    }
    let normed;
    let x = match prologue {
        Prologue::None => x,
        Prologue::SkipRmsNorm { epsilon } => {
            normed = skip_rms_norm(ctx, x_shape, x, epsilon)
                .map_err(|m| ort::Error::new(format!("{DOMAIN}.{op}: {m}")))?;
            &normed.0[..]
        }
    };
    let weights = Weights {
        format,
        codes,
        scale_min,
        blocks: shape.k / BLOCK,
    };
    let kernel = Kernel::detect();
    let input = Input::prepare(x, shape.m, activations, kernel);
    let rows = input.rows(x, shape.m);
    let out = SharedOut(y.as_mut_ptr());
    let per_task = match shape.m {
        1 => COLUMNS_PER_TOKEN_TASK,
        _ => width.div_ceil(PROMPT_TASKS).next_multiple_of(LANES),
    };
    let tasks = width.div_ceil(per_task);
    let failed = std::sync::atomic::AtomicBool::new(false);
    ctx.par_for(tasks, tasks, |task| {
        let first = task * per_task;
        let columns = first..(first + per_task).min(width);
        let run = || {
            SCRATCH.with_borrow_mut(|(part, tile, up)| {
                part.clear();
                part.resize(shape.m * columns.len(), 0.0);
                kernel.columns(&weights, &rows, columns.clone(), part, tile);
                if epilogue == Epilogue::SwiGlu {
                    // The same columns of the up half, N/2 rows further on.
                    up.clear();
                    up.resize(part.len(), 0.0);
                    let ups = columns.start + width..columns.end + width;
                    kernel.columns(&weights, &rows, ups, up, tile);
                    swiglu(part, up);
                }
                // SAFETY: each task writes only its own columns of `y`, which outlives `par_for`.
                unsafe { out.write_columns(width, columns.clone(), part) };
            })
        };
        // The tasks run on ONNX Runtime's threads, which a panic must not unwind.
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)).is_err() {
            failed.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    })?;
    match failed.into_inner() {
        true => Err(panicked(format)),
        false => Ok(()),
    }
}

/// What `MatMulQ4_1` does to `x` before its products: the `prologue` attribute.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prologue {
    /// `x` as it is (the attribute absent, or `"none"`).
    None,
    /// `"skip_rms_norm"`, with inputs 3 `skip` (the shape of `x`) and 4 `gamma` f32 `[K]` and the
    /// float attribute `epsilon`: the products take each row's `s / √(mean(s²) + ε) · γ`, with
    /// `s = x + skip`, and the optional output 1 `sum` is `s`. That is
    /// `com.microsoft.SkipSimplifiedLayerNormalization` with its outputs 0 and 3, computed in its
    /// order (`skip_rms_norm_row`), so a decoder layer's pre-norm takes no node of its own: on one
    /// token the cost of running that node at all was most of its time (bench/README.md,
    /// "Session 26").
    SkipRmsNorm { epsilon: f32 },
}

impl Prologue {
    /// Whether a node with this many inputs and outputs fits the prologue: `skip`, `gamma` and
    /// `sum` belong to "skip_rms_norm" alone, so a graph that gives them without it (whose
    /// products would silently ignore the norm) is refused when it loads.
    fn check_arity(self, inputs: usize, outputs: usize) -> Result<(), String> {
        match self {
            Prologue::None if inputs > 3 || outputs > 1 => Err(format!(
                "the node has {inputs} inputs and {outputs} outputs: inputs 3 `skip` and 4 \
                 `gamma` and output 1 `sum` are the \"skip_rms_norm\" prologue's, and the node \
                 has no `prologue` attribute"
            )),
            Prologue::SkipRmsNorm { .. } if inputs < 5 => Err(format!(
                "the \"skip_rms_norm\" prologue needs inputs 3 `skip` and 4 `gamma`; the node has \
                 {inputs} inputs"
            )),
            _ => Ok(()),
        }
    }

    fn parse(
        format: Format,
        value: Option<&str>,
        epsilon: Option<f32>,
    ) -> Result<Prologue, String> {
        match (format, value) {
            (_, None | Some("none")) => Ok(Prologue::None),
            (Format::Q4_1, Some("skip_rms_norm")) => match epsilon {
                Some(epsilon) if epsilon >= 0.0 => Ok(Prologue::SkipRmsNorm { epsilon }),
                Some(epsilon) => Err(format!(
                    "attribute `epsilon` is {epsilon}: the \"skip_rms_norm\" prologue takes a \
                     value of 0 or more"
                )),
                None => {
                    Err("the \"skip_rms_norm\" prologue needs the float attribute `epsilon`".into())
                }
            },
            (Format::Q8_0, Some(v)) => Err(format!(
                "attribute `prologue` is {v:?}: this operator takes only \"none\" (or no attribute)"
            )),
            (Format::Q4_1, Some(v)) => Err(format!(
                "attribute `prologue` is {v:?}: expected \"none\" or \"skip_rms_norm\""
            )),
        }
    }
}

/// The normalised rows a prologue gives the products, in a buffer that goes back to the calling
/// thread's `NORMED` when they are done (a prompt's rows are megabytes).
struct Normed(Vec<f32>);

impl Drop for Normed {
    fn drop(&mut self) {
        NORMED.set(std::mem::take(&mut self.0));
    }
}

thread_local! {
    static NORMED: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// The "skip_rms_norm" prologue of the node in `ctx` over `x`: writes output 1 `sum` where the
/// node has it, and returns the normalised rows.
fn skip_rms_norm(
    ctx: &ComputeContext,
    x_shape: &[i64],
    x: &[f32],
    epsilon: f32,
) -> Result<Normed, String> {
    let text = |e: ort::Error| e.to_string();
    let (Some(skip_value), Some(gamma_value)) =
        (ctx.input(3).map_err(text)?, ctx.input(4).map_err(text)?)
    else {
        return Err(
            "the \"skip_rms_norm\" prologue needs inputs 3 `skip` and 4 `gamma`".to_string(),
        );
    };
    let (skip_shape, skip) = skip_value.try_extract_tensor::<f32>().map_err(text)?;
    let (gamma_shape, gamma) = gamma_value.try_extract_tensor::<f32>().map_err(text)?;
    if &skip_shape[..] != x_shape {
        return Err(format!(
            "`skip` is {skip_shape:?}: expected the shape of `x`, {x_shape:?}"
        ));
    }
    let k = *x_shape.last().expect("x has a last axis (checked)");
    if gamma_shape[..] != [k] {
        return Err(format!("`gamma` is {gamma_shape:?}: expected f32 [{k}]"));
    }
    let k = k as usize;
    let mut normed = Normed(NORMED.take());
    normed.0.resize(x.len(), 0.0);
    let mut sum_value = match ctx.num_outputs().map_err(text)? {
        0 | 1 => None,
        _ => ctx.output(1, x_shape.to_vec()).map_err(text)?,
    };
    let mut sum = match sum_value.as_mut() {
        Some(value) => Some(value.try_extract_tensor_mut::<f32>().map_err(text)?.1),
        None => None,
    };
    for (r, out) in normed.0.chunks_exact_mut(k).enumerate() {
        let rows = r * k..(r + 1) * k;
        let sum_row = sum.as_deref_mut().map(|s| &mut s[rows.clone()]);
        skip_rms_norm_row(&x[rows.clone()], &skip[rows], gamma, epsilon, out, sum_row);
    }
    Ok(normed)
}

/// One row of the prologue, in the order of ONNX Runtime's f32 kernel for
/// SkipSimplifiedLayerNormalization, so that the two give the same bits: the squares summed one
/// after another from the first, separately rounded products and sums; `√(Σ / K + ε)`; then each
/// `s / rms · γ`, dividing first.
fn skip_rms_norm_row(
    x: &[f32],
    skip: &[f32],
    gamma: &[f32],
    epsilon: f32,
    out: &mut [f32],
    sum: Option<&mut [f32]>,
) {
    let mut squares = 0.0f32;
    for ((o, &a), &b) in out.iter_mut().zip(x).zip(skip) {
        let s = a + b;
        *o = s;
        squares += s * s;
    }
    if let Some(sum) = sum {
        sum.copy_from_slice(out);
    }
    let rms = (squares / x.len() as f32 + epsilon).sqrt();
    for (o, &g) in out.iter_mut().zip(gamma) {
        *o = *o / rms * g;
    }
}

/// What `MatMulQ4_1` does with its products before writing them: the `epilogue` attribute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epilogue {
    /// The products as they are (the attribute absent, or `"none"`): `[..., N]`.
    None,
    /// `"swiglu"`: the layer is a gate layer's N/2 rows stacked over an up layer's, and the output
    /// is `silu(gate) · up`, `[..., N/2]`, with `silu(g) = g · σ(g)`. A feed-forward's split,
    /// activation and product then take no nodes of their own: on one token those three small
    /// nodes per layer cost about as much as the layer's products.
    SwiGlu,
}

impl Epilogue {
    /// The attribute's value, as a graph names it.
    pub const fn attribute(self) -> &'static str {
        match self {
            Epilogue::None => "none",
            Epilogue::SwiGlu => "swiglu",
        }
    }

    fn parse(format: Format, value: Option<&str>) -> Result<Epilogue, String> {
        match (format, value) {
            (_, None | Some("none")) => Ok(Epilogue::None),
            (Format::Q4_1, Some("swiglu")) => Ok(Epilogue::SwiGlu),
            (Format::Q8_0, Some(v)) => Err(format!(
                "attribute `epilogue` is {v:?}: this operator takes only \"none\" (or no attribute)"
            )),
            (Format::Q4_1, Some(v)) => Err(format!(
                "attribute `epilogue` is {v:?}: expected \"none\" or \"swiglu\""
            )),
        }
    }

    /// The output's last axis for `n` weight rows.
    fn output_width(self, n: usize) -> Result<usize, String> {
        match self {
            Epilogue::None => Ok(n),
            Epilogue::SwiGlu if n.is_multiple_of(2) => Ok(n / 2),
            Epilogue::SwiGlu => Err(format!(
                "`codes` has {n} rows: the \"swiglu\" epilogue takes a gate half and an up half, \
                 an even number of rows"
            )),
        }
    }
}

/// `gate[i] ← silu(gate[i]) · up[i]`, with `σ(g)` from `e^−|g|`: `1 / (1 + e)` for `g ≥ 0`,
/// `e / (1 + e)` below, so the exponential never overflows.
fn swiglu(gate: &mut [f32], up: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 is present.
        return unsafe { swiglu_avx2(gate, up) };
    }
    swiglu_portable(gate, up)
}

/// The same loop compiled for AVX2: eight lanes instead of SSE2's four (the same operations, so
/// the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn swiglu_avx2(gate: &mut [f32], up: &[f32]) {
    swiglu_portable(gate, up)
}

#[inline(always)]
fn swiglu_portable(gate: &mut [f32], up: &[f32]) {
    for (g, &u) in gate.iter_mut().zip(up) {
        let e = crate::attention::exp_nonpositive(-g.abs());
        let sigmoid = if *g >= 0.0 {
            1.0 / (1.0 + e)
        } else {
            e / (1.0 + e)
        };
        *g = *g * sigmoid * u;
    }
}

/// The sizes `compute` works with, checked against each other.
#[derive(Debug, Clone, Copy)]
struct Shapes {
    m: usize,
    k: usize,
    n: usize,
}

impl Shapes {
    fn check(format: Format, x: &[i64], codes: &[i64], scales: &[i64]) -> Result<Shapes, String> {
        let k = match x.last() {
            Some(&k) if k > 0 && (k as usize).is_multiple_of(BLOCK) => k as usize,
            _ => {
                return Err(format!(
                    "`x` is {x:?}: expected [..., K] with K a positive multiple of {BLOCK}"
                ))
            }
        };
        let blocks = (k / BLOCK) as i64;
        let code_bytes = format.code_bytes();
        let code_type = match format {
            Format::Q4_1 => "u8",
            Format::Q8_0 => "i8",
        };
        let n = match codes {
            [n, b, bytes] if *n > 0 && *b == blocks && *bytes == code_bytes as i64 => *n,
            _ => {
                return Err(format!(
                    "`codes` is {codes:?}: expected {code_type} [N, {blocks}, {code_bytes}] for \
                     K = {k}"
                ))
            }
        };
        let want: &[i64] = match format {
            Format::Q4_1 => &[n, blocks, 2],
            Format::Q8_0 => &[n, blocks],
        };
        if scales != want {
            let name = format.scales_name();
            return Err(format!("`{name}` is {scales:?}: expected f32 {want:?}"));
        }
        let m = x[..x.len() - 1].iter().product::<i64>() as usize;
        Ok(Shapes {
            m,
            k,
            n: n as usize,
        })
    }
}

/// One layer's weights as the operator receives them (for Q8_0, `scale_min` holds only `d`).
struct Weights<'a> {
    format: Format,
    codes: &'a [u8],
    scale_min: &'a [f32],
    blocks: usize,
}

impl Weights<'_> {
    fn row(&self, n: usize) -> (&[u8], &[f32]) {
        let (b, bytes, scales) = (self.blocks, self.format.code_bytes(), self.format.scales());
        (
            &self.codes[n * b * bytes..(n + 1) * b * bytes],
            &self.scale_min[n * b * scales..(n + 1) * b * scales],
        )
    }
}

/// The input rows, `[M, K]`, with their block sums, and their Q8_1 blocks when the layer's
/// activations are quantised (`sums` then are the quantised blocks' sums).
struct Rows<'a> {
    x: &'a [f32],
    sums: &'a [f32],
    m: usize,
    q8: Option<&'a Q8Rows>,
}

/// How a layer's kernel takes its input rows: the `activations` attribute of `MatMulQ4_1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activations {
    /// As they are (the attribute absent, or `"f32"`).
    F32,
    /// Each block of 32 rounded to 8-bit codes with one f32 scale first (`"q8_1"`, llama.cpp's
    /// companion format of Q4_1), so that one token's products are integer dot products.
    Q8_1,
}

impl Activations {
    /// The attribute's value, as a graph names it.
    pub const fn attribute(self) -> &'static str {
        match self {
            Activations::F32 => "f32",
            Activations::Q8_1 => "q8_1",
        }
    }

    fn parse(format: Format, value: Option<&str>) -> Result<Activations, String> {
        match (format, value) {
            (_, None | Some("f32")) => Ok(Activations::F32),
            (Format::Q4_1, Some("q8_1")) => Ok(Activations::Q8_1),
            (Format::Q8_0, Some(v)) => Err(format!(
                "attribute `activations` is {v:?}: this operator takes only \"f32\" (or no attribute)"
            )),
            (Format::Q4_1, Some(v)) => Err(format!(
                "attribute `activations` is {v:?}: expected \"f32\" or \"q8_1\""
            )),
        }
    }
}

/// Input rows in Q8_1 blocks: per block of 32, `d = amax / 127` and codes
/// `q = round_half_even(x · 127 / amax)` (all 0 with `d = 0` when the block is 0); each stands for
/// `x' = d · q`. With each block's `d` goes `s = d · Σ q`, the pairs laid out as Q4_1's `d` and
/// `m` are. A block with a value that is not finite gets `d` and `s` NaN, so the products it
/// enters are NaN too.
struct Q8Rows {
    codes: Vec<i8>,
    scale_sum: Vec<f32>,
}

impl Q8Rows {
    fn quantise(x: &[f32]) -> Q8Rows {
        let mut q = Q8Rows {
            codes: vec![0; x.len()],
            scale_sum: vec![0.0; 2 * (x.len() / BLOCK)],
        };
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2; the lengths are set above.
            unsafe { q.quantise_avx2::<false>(x, &mut []) };
            return q;
        }
        q.quantise_portable(x);
        q
    }

    /// `x'` of every value of `x`, written into `values` (resized), and each block's `s`: the
    /// rounding as `quantise` and `dequantised` do it, without keeping the codes.
    fn round_trip(x: &[f32], values: &mut Vec<f32>) -> Vec<f32> {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            let mut q = Q8Rows {
                codes: Vec::new(),
                scale_sum: vec![0.0; 2 * (x.len() / BLOCK)],
            };
            values.resize(x.len(), 0.0);
            // SAFETY: the CPU has AVX2; `values` holds a value for each of `x`.
            unsafe { q.quantise_avx2::<true>(x, values) };
            return q.sums();
        }
        let q = Q8Rows::quantise(x);
        *values = q.dequantised();
        q.sums()
    }

    fn quantise_portable(&mut self, x: &[f32]) {
        // Adding and taking away 1.5 · 2^23 rounds |v| < 2^22 to the nearest integer, ties to
        // even, in the default rounding mode and in plain f32 arithmetic that vectorises
        // (`round_ties_even` is a library call on x86-64 without SSE 4.1).
        const ROUNDER: f32 = 12_582_912.0;
        let blocks = x
            .chunks_exact(BLOCK)
            .zip(self.codes.chunks_exact_mut(BLOCK));
        for ((xb, codes), ds) in blocks.zip(self.scale_sum.chunks_exact_mut(2)) {
            let amax = xb.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            let finite = xb.iter().all(|v| v.is_finite());
            let mut total = 0i32;
            if amax > 0.0 && finite {
                let inverse = 127.0 / amax;
                for (c, v) in codes.iter_mut().zip(xb) {
                    let r = ((v * inverse + ROUNDER) - ROUNDER).clamp(-127.0, 127.0) as i32;
                    *c = r as i8;
                    total += r;
                }
            }
            let d = if finite { amax / 127.0 } else { f32::NAN };
            ds.copy_from_slice(&[d, d * total as f32]);
        }
    }

    /// `quantise_portable` in AVX2, with the same bits: `round_ps` to nearest rounds ties to even
    /// as the portable addition does, and the codes' sums are exact either way.
    ///
    /// With `VALUES` it writes each `x'` into `values` instead of the codes (`self.codes` is then
    /// empty), the same bits as `dequantised`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn quantise_avx2<const VALUES: bool>(&mut self, x: &[f32], values: &mut [f32]) {
        use std::arch::x86_64::*;
        let magnitude = _mm256_set1_ps(f32::from_bits(0x7fff_ffff));
        let infinity = _mm256_set1_ps(f32::INFINITY);
        // packs_epi32 and packs_epi16 interleave the 128-bit halves; this puts the codes back.
        let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        let blocks = x.len() / BLOCK;
        for b in 0..blocks {
            let p = x.as_ptr().add(b * BLOCK);
            let v: [__m256; 4] = std::array::from_fn(|i| _mm256_loadu_ps(p.add(8 * i)));
            let a: [__m256; 4] = std::array::from_fn(|i| _mm256_and_ps(v[i], magnitude));
            let finite = a
                .iter()
                .all(|&a| _mm256_movemask_ps(_mm256_cmp_ps(a, infinity, _CMP_LT_OQ)) == 0xff);
            let m = _mm256_max_ps(_mm256_max_ps(a[0], a[1]), _mm256_max_ps(a[2], a[3]));
            let m = _mm_max_ps(_mm256_castps256_ps128(m), _mm256_extractf128_ps(m, 1));
            let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
            let amax = _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps(m, m, 1)));
            let mut total = 0i32;
            let d = if finite { amax / 127.0 } else { f32::NAN };
            let out = self.codes.as_mut_ptr().wrapping_add(b * BLOCK) as *mut __m256i;
            let rounded_out = values.as_mut_ptr().wrapping_add(b * BLOCK);
            if amax > 0.0 && finite {
                let inverse = _mm256_set1_ps(127.0 / amax);
                let rounded: [__m256; 4] = std::array::from_fn(|i| {
                    let scaled = _mm256_mul_ps(v[i], inverse);
                    _mm256_round_ps(scaled, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC)
                });
                let r: [__m256i; 4] = std::array::from_fn(|i| _mm256_cvtps_epi32(rounded[i]));
                let sum =
                    _mm256_add_epi32(_mm256_add_epi32(r[0], r[1]), _mm256_add_epi32(r[2], r[3]));
                let sum = _mm_add_epi32(
                    _mm256_castsi256_si128(sum),
                    _mm256_extracti128_si256(sum, 1),
                );
                let sum = _mm_add_epi32(sum, _mm_unpackhi_epi64(sum, sum));
                total = _mm_cvtsi128_si32(_mm_add_epi32(sum, _mm_shuffle_epi32(sum, 1)));
                if VALUES {
                    // From the integers, not `rounded`: a code of 0 is +0 as in `dequantised`,
                    // where rounding a small negative value gave -0.
                    for (i, r) in r.iter().enumerate() {
                        let code = _mm256_cvtepi32_ps(*r);
                        let value = _mm256_mul_ps(_mm256_set1_ps(d), code);
                        _mm256_storeu_ps(rounded_out.add(8 * i), value);
                    }
                } else {
                    let words = _mm256_packs_epi16(
                        _mm256_packs_epi32(r[0], r[1]),
                        _mm256_packs_epi32(r[2], r[3]),
                    );
                    _mm256_storeu_si256(out, _mm256_permutevar8x32_epi32(words, order));
                }
            } else if VALUES {
                // d · 0: zeros, or NaN for a block with a value that is not finite.
                let zero = _mm256_mul_ps(_mm256_set1_ps(d), _mm256_setzero_ps());
                for i in 0..4 {
                    _mm256_storeu_ps(rounded_out.add(8 * i), zero);
                }
            } else {
                _mm256_storeu_si256(out, _mm256_setzero_si256());
            }
            *self.scale_sum.get_unchecked_mut(2 * b) = d;
            *self.scale_sum.get_unchecked_mut(2 * b + 1) = d * total as f32;
        }
    }

    #[cfg(test)]
    fn scale(&self, block: usize) -> f32 {
        self.scale_sum[2 * block]
    }

    /// Each block's `s`, the sum of its `x'`.
    fn sums(&self) -> Vec<f32> {
        self.scale_sum.iter().skip(1).step_by(2).copied().collect()
    }

    /// `x'` = `d · q` of every value (exact in f32).
    fn dequantised(&self) -> Vec<f32> {
        let mut x = vec![0.0; self.codes.len()];
        for ((out, codes), &d) in x
            .chunks_exact_mut(BLOCK)
            .zip(self.codes.chunks_exact(BLOCK))
            .zip(self.scale_sum.iter().step_by(2))
        {
            for (o, &c) in out.iter_mut().zip(codes) {
                *o = d * c as f32;
            }
        }
        x
    }
}

/// The sums of each input row over each block, `[M, K / 32]`.
fn block_sums(x: &[f32]) -> Vec<f32> {
    x.chunks_exact(BLOCK)
        .map(|b| {
            let mut s = 0.0f32;
            for j in 0..LANES {
                s += b[j] + b[j + LANES];
            }
            s
        })
        .collect()
}

/// The input rows as a kernel takes them. With Q8_1 activations: their blocks, for the integer
/// products of one row, or their rounded values `x'` where floats are multiplied instead (several
/// rows, or a CPU without the integer kernel), with the blocks' sums of `x'` either way.
struct Input {
    q8: Option<Q8Rows>,
    rounded: Option<Vec<f32>>,
    sums: Vec<f32>,
}

impl Input {
    fn prepare(x: &[f32], m: usize, activations: Activations, kernel: Kernel) -> Input {
        match activations {
            Activations::F32 => Input {
                q8: None,
                rounded: None,
                sums: block_sums(x),
            },
            Activations::Q8_1 if m == 1 && kernel.has_integer_products() => {
                let q8 = Q8Rows::quantise(x);
                Input {
                    rounded: None,
                    sums: q8.sums(),
                    q8: Some(q8),
                }
            }
            Activations::Q8_1 => {
                // A prompt's rows are megabytes: the buffer is kept for the next call (`drop`).
                let mut values = ROUNDED.take();
                let sums = Q8Rows::round_trip(x, &mut values);
                Input {
                    q8: None,
                    rounded: Some(values),
                    sums,
                }
            }
        }
    }

    fn rows<'a>(&'a self, x: &'a [f32], m: usize) -> Rows<'a> {
        Rows {
            x: self.rounded.as_deref().unwrap_or(x),
            sums: &self.sums,
            m,
            q8: self.q8.as_ref(),
        }
    }
}

impl Drop for Input {
    fn drop(&mut self) {
        if let Some(values) = self.rounded.take() {
            ROUNDED.set(values);
        }
    }
}

thread_local! {
    /// The rounded rows' buffer of the calls on this thread (`Input::prepare`).
    static ROUNDED: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// `y`'s storage, written by the pool's tasks column range by column range.
struct SharedOut(*mut f32);

// SAFETY: tasks write disjoint columns (see `write_columns`).
unsafe impl Sync for SharedOut {}
unsafe impl Send for SharedOut {}

impl SharedOut {
    /// Copies `part` (`[M, columns.len()]`) into `columns` of the `[M, n]` output.
    ///
    /// # Safety
    /// No other thread writes these columns meanwhile, and the output holds `M · n` floats.
    unsafe fn write_columns(&self, n: usize, columns: std::ops::Range<usize>, part: &[f32]) {
        let width = columns.len();
        for (r, row) in part.chunks_exact(width).enumerate() {
            let dst = self.0.add(r * n + columns.start);
            std::ptr::copy_nonoverlapping(row.as_ptr(), dst, width);
        }
    }
}

/// The instruction set one token's products run with on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kernel {
    /// Portable code with fused multiply-adds (`f32::mul_add`): the same bits as `Avx2Fma`. On x86
    /// only the tests run it, as the reference for those bits: there `mul_add` is a call into the
    /// C library for every product.
    #[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    /// AVX-512 F, BW, VL and VNNI (with AVX2 and FMA) for one token's products: the same bits as
    /// `Avx2Fma` in about half the instructions (`avx512`); several rows as `Avx2Fma`.
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// x86 without AVX2 and FMA: the portable form with separate multiplies and adds. There
    /// `f32::mul_add` is a call into the C library for every product, which made the portable
    /// form 40 – 60 times slower than `Avx2Fma` for one token even on a CPU with the instruction
    /// (`tests::kernel_times`). Its bits differ from the fused forms' by float rounding.
    #[cfg(target_arch = "x86_64")]
    Unfused,
}

impl Kernel {
    fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        return if avx512::available() {
            Kernel::Avx512
        } else if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            Kernel::Avx2Fma
        } else {
            Kernel::Unfused
        };
        #[cfg(not(target_arch = "x86_64"))]
        Kernel::Portable
    }

    /// Whether one row in Q8_1 blocks takes the integer products (`dot_q8`). `Unfused` multiplies
    /// its floats `x'` instead: its integer loop does not vectorise, and took twice as long as the
    /// float one (`tests::kernel_times`).
    fn has_integer_products(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self == Kernel::Unfused {
            return false;
        }
        true
    }

    /// `part[r, c] = y[r, columns.start + c]` for every input row `r`. One input row (decoding
    /// a token) reads each weight once from its 4-bit codes; several (a prompt) dequantise the
    /// columns' weights once and multiply them as one matrix.
    fn columns(
        self,
        w: &Weights,
        rows: &Rows,
        columns: std::ops::Range<usize>,
        part: &mut [f32],
        tile: &mut Vec<f32>,
    ) {
        let &Rows { x, sums, m, q8 } = rows;
        if m > 1 {
            return self.columns_dequantised(w, x, m, columns, part, tile);
        }
        if let Some(q8) = q8 {
            return self.columns_q8(w, q8, columns, part);
        }
        match self {
            Kernel::Portable => portable_columns::<true>(w, x, sums, columns, part),
            #[cfg(target_arch = "x86_64")]
            Kernel::Unfused => portable_columns::<false>(w, x, sums, columns, part),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => match w.format {
                Format::Q4_1 => avx2_columns::<false>(w, x, sums, columns, part),
                Format::Q8_0 => avx2_columns::<true>(w, x, sums, columns, part),
            },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => match w.format {
                Format::Q4_1 => avx512::columns::<false>(w, x, sums, columns, part),
                Format::Q8_0 => avx512::columns::<true>(w, x, sums, columns, part),
            },
        }
    }

    /// One input row in Q8_1 blocks against Q4_1 weights (`Activations::Q8_1`).
    fn columns_q8(
        self,
        w: &Weights,
        q8: &Q8Rows,
        columns: std::ops::Range<usize>,
        part: &mut [f32],
    ) {
        debug_assert_eq!(
            w.format,
            Format::Q4_1,
            "Activations::parse allows Q8_1 only for Q4_1"
        );
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => avx2_columns_q8(w, q8, columns, part),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => avx512::columns_q8(w, q8, columns, part),
            _ => {
                for (c, n) in columns.enumerate() {
                    let (codes, sm) = w.row(n);
                    part[c] = dot_q8(codes, sm, q8);
                }
            }
        }
    }

    /// Several input rows: the columns' weights dequantised to f32, then one matrix product.
    fn columns_dequantised(
        self,
        w: &Weights,
        x: &[f32],
        m: usize,
        columns: std::ops::Range<usize>,
        part: &mut [f32],
        tile: &mut Vec<f32>,
    ) {
        let k = w.blocks * BLOCK;
        let width = columns.len();
        tile.resize(width * k, 0.0);
        for (t, n) in columns.enumerate() {
            let (codes, sm) = w.row(n);
            let row = &mut tile[t * k..(t + 1) * k];
            match (self, w.format) {
                // d · q is exact in f32 (an f16 times a byte), so every form gives these bits.
                (_, Format::Q8_0) => dequantise_q8_0(codes, sm, row),
                (Kernel::Portable, Format::Q4_1) => dequantise::<true>(codes, sm, row),
                #[cfg(target_arch = "x86_64")]
                (Kernel::Unfused, Format::Q4_1) => dequantise::<false>(codes, sm, row),
                // SAFETY: `detect` saw AVX2 and FMA on this CPU (AVX-512's kernel needs both).
                #[cfg(target_arch = "x86_64")]
                (Kernel::Avx2Fma | Kernel::Avx512, Format::Q4_1) => unsafe {
                    dequantise_avx2(codes, sm, row)
                },
            }
        }
        let x = ndarray::ArrayView2::from_shape((m, k), x).expect("x holds M rows of K");
        let tile =
            ndarray::ArrayView2::from_shape((width, k), &tile[..]).expect("tile sized above");
        let mut out =
            ndarray::ArrayViewMut2::from_shape((m, width), part).expect("part holds M rows");
        ndarray::linalg::general_mat_mul(1.0, &x, &tile.t(), 0.0, &mut out);
    }
}

/// `a · b + c`, rounded once when `FUSED`.
#[inline(always)]
fn multiply_add<const FUSED: bool>(a: f32, b: f32, c: f32) -> f32 {
    match FUSED {
        true => a.mul_add(b, c),
        false => a * b + c,
    }
}

/// `part[c] = y[columns.start + c]` of one input row, one weight row at a time.
fn portable_columns<const FUSED: bool>(
    w: &Weights,
    x: &[f32],
    sums: &[f32],
    columns: std::ops::Range<usize>,
    part: &mut [f32],
) {
    for (c, n) in columns.enumerate() {
        let (codes, sm) = w.row(n);
        part[c] = dot_codes::<FUSED>(w.format, codes, sm, x, sums);
    }
}

/// One output of one input row, from the codes: per block, `d · Σ q·x` in 16 lanes, plus (Q4_1)
/// `m · Σ x`; the multiply-adds fused when `FUSED`.
#[inline(always)]
fn dot_codes<const FUSED: bool>(
    format: Format,
    codes: &[u8],
    sm: &[f32],
    x: &[f32],
    sums: &[f32],
) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut offset = 0.0f32;
    for ((block, xb), (dm, s)) in codes
        .chunks_exact(format.code_bytes())
        .zip(x.chunks_exact(BLOCK))
        .zip(sm.chunks_exact(format.scales()).zip(sums))
    {
        for j in 0..LANES {
            let (lo, hi) = format.code_pair(block, j);
            let t = multiply_add::<FUSED>(hi, xb[j + LANES], lo * xb[j]);
            acc[j] = multiply_add::<FUSED>(dm[0], t, acc[j]);
        }
        if format == Format::Q4_1 {
            offset = multiply_add::<FUSED>(dm[1], *s, offset);
        }
    }
    lane_sum(&acc) + offset
}

/// One output of one Q8_1 input row against a Q4_1 weight row. Blocks go in pairs: block `b`
/// of a pair adds to lanes `4p .. 4p + 4` (`p` its place in the pair; a last, unpaired block is
/// in place 0). Lane `l` of a block is the exact integer sum of the products of codes
/// `4l .. 4l + 4` and `16 + 4l .. 16 + 4l + 4`, times `d_w · d_x`, in a fused multiply-add.
/// The minimums' terms `m · s` are added up by place too, product then sum.
#[inline(always)]
fn dot_q8(codes: &[u8], sm: &[f32], q8: &Q8Rows) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut offset = [0.0f32; 2];
    for (b, ((block, dm), xq)) in codes
        .chunks_exact(BLOCK / 2)
        .zip(sm.chunks_exact(2))
        .zip(q8.codes.chunks_exact(BLOCK))
        .enumerate()
    {
        let place = b % 2;
        let (dx, s) = (q8.scale_sum[2 * b], q8.scale_sum[2 * b + 1]);
        let scale = dm[0] * dx;
        for l in 0..4 {
            let mut sum = 0i32;
            for j in 4 * l..4 * l + 4 {
                sum += (block[j] & 0x0f) as i32 * xq[j] as i32;
                sum += (block[j] >> 4) as i32 * xq[j + LANES] as i32;
            }
            let lane = &mut acc[4 * place + l];
            *lane = scale.mul_add(sum as f32, *lane);
        }
        offset[place] += dm[1] * s;
    }
    let quarter: [f32; 4] = std::array::from_fn(|j| acc[j] + acc[j + 4]);
    (quarter[0] + quarter[2]) + (quarter[1] + quarter[3]) + (offset[0] + offset[1])
}

/// `dot_q8` of one input row in AVX2 and FMA, two weight rows at a time sharing the loads of x.
#[cfg(target_arch = "x86_64")]
fn avx2_columns_q8(w: &Weights, q8: &Q8Rows, columns: std::ops::Range<usize>, part: &mut [f32]) {
    let mut c = 0;
    let mut n = columns.start;
    while n < columns.end {
        let a = w.row(n);
        let b = if n + 1 < columns.end { w.row(n + 1) } else { a };
        // SAFETY: `Kernel::detect` saw AVX2 and FMA on this CPU (the only way to this kernel);
        // the rows and the quantised x have the lengths `Shapes::check` checked.
        let (ya, yb) = unsafe { dot_pair_q8_avx2(a, b, q8) };
        part[c] = ya;
        if n + 1 < columns.end {
            part[c + 1] = yb;
        }
        c += 2;
        n += 2;
    }
}

/// `dot_q8` of two weight rows, operation for operation, so it gives the same bits: a pair of
/// blocks is one register of low nibbles (codes 0 – 15 of both blocks) and one of high nibbles.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_pair_q8_avx2(
    (codes_a, sm_a): (&[u8], &[f32]),
    (codes_b, sm_b): (&[u8], &[f32]),
    q8: &Q8Rows,
) -> (f32, f32) {
    use std::arch::x86_64::*;
    let blocks = q8.scale_sum.len() / 2;
    debug_assert!(codes_a.len() == blocks * BLOCK / 2 && codes_b.len() == codes_a.len());
    debug_assert!(q8.codes.len() == blocks * BLOCK && sm_a.len() == 2 * blocks);
    let nibble = _mm256_set1_epi8(0x0f);
    let ones = _mm256_set1_epi16(1);
    // Lane 0 of a pair's scale_sum product, `d_w · d_x` of its first block, into lanes 0 – 3,
    // lane 2 (the second block's) into lanes 4 – 7.
    let spread = _mm256_setr_epi32(0, 0, 0, 0, 2, 2, 2, 2);
    let (mut acc_a, mut acc_b) = (_mm256_setzero_ps(), _mm256_setzero_ps());
    // Lanes 1 and 3: the pairs' first and second blocks' `m · s`.
    let (mut offset_a, mut offset_b) = (_mm_setzero_ps(), _mm_setzero_ps());
    // One pair of blocks of both rows: `x` their 64 input codes, `xs` their [d, s, d, s], `codes`
    // and `sm` pointers to each row's 32 code bytes and [d, m, d, m].
    macro_rules! pair {
        ($x:expr, $xs:expr, $codes_a:expr, $sm_a:expr, $codes_b:expr, $sm_b:expr) => {{
            let x: *const i8 = $x;
            let at =
                |half: usize, block: usize| x.add(block * BLOCK + half * LANES) as *const __m128i;
            let x_low = _mm256_loadu2_m128i(at(0, 1), at(0, 0));
            let x_high = _mm256_loadu2_m128i(at(1, 1), at(1, 0));
            let xs = _mm_loadu_ps($xs);
            for (codes, sm, acc, offset) in [
                ($codes_a, $sm_a, &mut acc_a, &mut offset_a),
                ($codes_b, $sm_b, &mut acc_b, &mut offset_b),
            ] {
                let codes: *const u8 = codes;
                let raw = _mm256_loadu_si256(codes as *const __m256i);
                let low = _mm256_and_si256(raw, nibble);
                let high = _mm256_and_si256(_mm256_srli_epi16(raw, 4), nibble);
                // Codes are at most 15 and |x codes| at most 127: no sum here saturates (≤ 7620).
                let pairs = _mm256_add_epi16(
                    _mm256_maddubs_epi16(low, x_low),
                    _mm256_maddubs_epi16(high, x_high),
                );
                let fours = _mm256_cvtepi32_ps(_mm256_madd_epi16(pairs, ones));
                let products = _mm_mul_ps(_mm_loadu_ps(sm), xs);
                let scale = _mm256_permutevar8x32_ps(_mm256_castps128_ps256(products), spread);
                *acc = _mm256_fmadd_ps(scale, fours, *acc);
                *offset = _mm_add_ps(*offset, products);
            }
        }};
    }
    let mut b = 0;
    while b + 1 < blocks {
        pair!(
            q8.codes.as_ptr().add(b * BLOCK),
            q8.scale_sum.as_ptr().add(2 * b),
            codes_a.as_ptr().add(b * BLOCK / 2),
            sm_a.as_ptr().add(2 * b),
            codes_b.as_ptr().add(b * BLOCK / 2),
            sm_b.as_ptr().add(2 * b)
        );
        b += 2;
    }
    if b < blocks {
        // The unpaired last block (place 0), paired with a block of zeros: its codes and scales
        // are 0, so it adds 0 to lanes 4 – 7 and to the second place's minimum.
        let mut x = [0i8; 2 * BLOCK];
        x[..BLOCK].copy_from_slice(&q8.codes[b * BLOCK..]);
        let mut xs = [0.0f32; 4];
        xs[..2].copy_from_slice(&q8.scale_sum[2 * b..]);
        let padded = |codes: &[u8], sm: &[f32]| {
            let (mut c, mut d) = ([0u8; BLOCK], [0.0f32; 4]);
            c[..BLOCK / 2].copy_from_slice(&codes[b * BLOCK / 2..]);
            d[..2].copy_from_slice(&sm[2 * b..]);
            (c, d)
        };
        let ((ca, da), (cb, db)) = (padded(codes_a, sm_a), padded(codes_b, sm_b));
        pair!(
            x.as_ptr(),
            xs.as_ptr(),
            ca.as_ptr(),
            da.as_ptr(),
            cb.as_ptr(),
            db.as_ptr()
        );
    }
    let total = |acc, offset: __m128| {
        let places = _mm_add_ss(
            _mm_shuffle_ps(offset, offset, 1),
            _mm_shuffle_ps(offset, offset, 3),
        );
        lane_sum8_avx2(acc) + _mm_cvtss_f32(places)
    };
    (total(acc_a, offset_a), total(acc_b, offset_b))
}

/// The 8 lanes' sum in `dot_q8`'s order: quarter[j] = acc[j] + acc[j + 4], then
/// (q0 + q2) + (q1 + q3).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn lane_sum8_avx2(acc: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let quarter = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps(acc, 1));
    let pairs = _mm_add_ps(quarter, _mm_movehl_ps(quarter, quarter));
    _mm_cvtss_f32(_mm_add_ss(pairs, _mm_shuffle_ps(pairs, pairs, 1)))
}

/// `part[c] = y[columns.start + c]` of one input row in AVX2 and FMA, two weight rows at a time
/// sharing the loads of x; Q8_0's codes when `Q8`, Q4_1's otherwise.
#[cfg(target_arch = "x86_64")]
fn avx2_columns<const Q8: bool>(
    w: &Weights,
    x: &[f32],
    sums: &[f32],
    columns: std::ops::Range<usize>,
    part: &mut [f32],
) {
    let mut c = 0;
    let mut n = columns.start;
    while n + 1 < columns.end {
        let (a, b) = (w.row(n), w.row(n + 1));
        // SAFETY: `Kernel::detect` saw AVX2 and FMA on this CPU (the only way to this kernel);
        // the rows and x have the lengths `Shapes::check` checked.
        let (ya, yb) = unsafe { dot_pair_avx2::<Q8>(a, b, x, sums) };
        part[c] = ya;
        part[c + 1] = yb;
        c += 2;
        n += 2;
    }
    if n < columns.end {
        let a = w.row(n);
        // SAFETY: as above; the last row is paired with itself.
        part[c] = unsafe { dot_pair_avx2::<Q8>(a, a, x, sums) }.0;
    }
}

/// `dot_codes` of two weight rows in AVX2 and FMA, operation for operation (lanes 0 – 7 and
/// 8 – 15 in two registers, the same lane sum), so it gives the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_pair_avx2<const Q8: bool>(
    (codes_a, sm_a): (&[u8], &[f32]),
    (codes_b, sm_b): (&[u8], &[f32]),
    x: &[f32],
    sums: &[f32],
) -> (f32, f32) {
    use std::arch::x86_64::*;
    let format = if Q8 { Format::Q8_0 } else { Format::Q4_1 };
    let (bytes, scales) = (format.code_bytes(), format.scales());
    let blocks = sums.len();
    debug_assert!(codes_a.len() == blocks * bytes && codes_b.len() == codes_a.len());
    debug_assert!(
        x.len() == blocks * BLOCK && sm_a.len() == scales * blocks && sm_b.len() == sm_a.len()
    );
    let nibble = _mm256_set1_epi32(0x0f);
    let zero = _mm256_setzero_ps();
    let (mut acc_a0, mut acc_a1, mut acc_b0, mut acc_b1) = (zero, zero, zero, zero);
    let (mut offset_a, mut offset_b) = (0.0f32, 0.0f32);
    for b in 0..blocks {
        let xp = x.as_ptr().add(b * BLOCK);
        let (x_lo0, x_lo1) = (_mm256_loadu_ps(xp), _mm256_loadu_ps(xp.add(8)));
        let (x_hi0, x_hi1) = (
            _mm256_loadu_ps(xp.add(LANES)),
            _mm256_loadu_ps(xp.add(LANES + 8)),
        );
        let s = *sums.get_unchecked(b);
        if Q8 {
            // A byte per weight outruns what one thread's demand loads fetch: the output layer
            // took 4.6 ms on one thread without asking for the codes 1 KiB ahead and 2.1 with
            // (tests::kernel_times; Q4_1's half byte did not change). A prefetch past the end
            // of the rows is only a hint and does not fault.
            const AHEAD: usize = 1024;
            for row in [codes_a, codes_b] {
                let at = row.as_ptr().wrapping_add(b * bytes + AHEAD);
                _mm_prefetch::<_MM_HINT_T0>(at as *const i8);
            }
        }
        for (codes, sm, acc0, acc1, offset) in [
            (codes_a, sm_a, &mut acc_a0, &mut acc_a1, &mut offset_a),
            (codes_b, sm_b, &mut acc_b0, &mut acc_b1, &mut offset_b),
        ] {
            let p = codes.as_ptr().add(b * bytes);
            // Macros rather than closures, which would not be compiled with this function's
            // target features.
            macro_rules! load {
                ($at:expr) => {
                    _mm_loadl_epi64(p.add($at) as *const __m128i)
                };
            }
            macro_rules! code {
                ($at:expr) => {
                    _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(load!($at)))
                };
            }
            let (lo0, hi0, lo1, hi1) = if Q8 {
                // Codes 0 – 7, 8 – 15, 16 – 23 and 24 – 31 in bytes of the same numbers.
                (code!(0), code!(LANES), code!(8), code!(LANES + 8))
            } else {
                // Bytes 0 – 7 hold codes 0 – 7 and 16 – 23, bytes 8 – 15 codes 8 – 15 and 24 – 31.
                let bytes0 = _mm256_cvtepu8_epi32(load!(0));
                let bytes1 = _mm256_cvtepu8_epi32(load!(8));
                (
                    _mm256_cvtepi32_ps(_mm256_and_si256(bytes0, nibble)),
                    _mm256_cvtepi32_ps(_mm256_srli_epi32(bytes0, 4)),
                    _mm256_cvtepi32_ps(_mm256_and_si256(bytes1, nibble)),
                    _mm256_cvtepi32_ps(_mm256_srli_epi32(bytes1, 4)),
                )
            };
            let t0 = _mm256_fmadd_ps(hi0, x_hi0, _mm256_mul_ps(lo0, x_lo0));
            let t1 = _mm256_fmadd_ps(hi1, x_hi1, _mm256_mul_ps(lo1, x_lo1));
            let d = _mm256_set1_ps(*sm.get_unchecked(scales * b));
            *acc0 = _mm256_fmadd_ps(d, t0, *acc0);
            *acc1 = _mm256_fmadd_ps(d, t1, *acc1);
            if !Q8 {
                *offset = sm.get_unchecked(2 * b + 1).mul_add(s, *offset);
            }
        }
    }
    (
        lane_sum_avx2(acc_a0, acc_a1) + offset_a,
        lane_sum_avx2(acc_b0, acc_b1) + offset_b,
    )
}

/// `lane_sum` of lanes 0 – 7 and 8 – 15: half[j] = acc[j] + acc[j + 8], quarter[j] = half[j] +
/// half[j + 4], then (q0 + q2) + (q1 + q3).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn lane_sum_avx2(acc0: std::arch::x86_64::__m256, acc1: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let half = _mm256_add_ps(acc0, acc1);
    let quarter = _mm_add_ps(_mm256_castps256_ps128(half), _mm256_extractf128_ps(half, 1));
    let pairs = _mm_add_ps(quarter, _mm_movehl_ps(quarter, quarter));
    _mm_cvtss_f32(_mm_add_ss(pairs, _mm_shuffle_ps(pairs, pairs, 1)))
}

/// `d · q` for each weight of a Q8_0 row.
fn dequantise_q8_0(codes: &[u8], scales: &[f32], out: &mut [f32]) {
    for ((block, d), o) in codes
        .chunks_exact(BLOCK)
        .zip(scales)
        .zip(out.chunks_exact_mut(BLOCK))
    {
        for (o, &q) in o.iter_mut().zip(block) {
            *o = d * q as i8 as f32;
        }
    }
}

/// `d · q + m` for each weight of a Q4_1 row, the multiply-add fused when `FUSED`.
fn dequantise<const FUSED: bool>(codes: &[u8], sm: &[f32], out: &mut [f32]) {
    for ((block, dm), o) in codes
        .chunks_exact(BLOCK / 2)
        .zip(sm.chunks_exact(2))
        .zip(out.chunks_exact_mut(BLOCK))
    {
        for j in 0..LANES {
            o[j] = multiply_add::<FUSED>(dm[0], (block[j] & 0x0f) as f32, dm[1]);
            o[j + LANES] = multiply_add::<FUSED>(dm[0], (block[j] >> 4) as f32, dm[1]);
        }
    }
}

/// `dequantise` in AVX2 and FMA (the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dequantise_avx2(codes: &[u8], sm: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let blocks = sm.len() / 2;
    debug_assert!(codes.len() == blocks * BLOCK / 2 && out.len() == blocks * BLOCK);
    let nibble = _mm256_set1_epi32(0x0f);
    for b in 0..blocks {
        let p = codes.as_ptr().add(b * BLOCK / 2);
        let d = _mm256_set1_ps(*sm.get_unchecked(2 * b));
        let m = _mm256_set1_ps(*sm.get_unchecked(2 * b + 1));
        let o = out.as_mut_ptr().add(b * BLOCK);
        for half in 0..2 {
            let bytes = _mm256_cvtepu8_epi32(_mm_loadl_epi64(p.add(8 * half) as *const __m128i));
            let lo = _mm256_cvtepi32_ps(_mm256_and_si256(bytes, nibble));
            let hi = _mm256_cvtepi32_ps(_mm256_srli_epi32(bytes, 4));
            _mm256_storeu_ps(o.add(8 * half), _mm256_fmadd_ps(d, lo, m));
            _mm256_storeu_ps(o.add(LANES + 8 * half), _mm256_fmadd_ps(d, hi, m));
        }
    }
}

fn lane_sum(acc: &[f32; LANES]) -> f32 {
    let mut half = [0.0f32; LANES / 2];
    for j in 0..LANES / 2 {
        half[j] = acc[j] + acc[j + LANES / 2];
    }
    let mut quarter = [0.0f32; LANES / 4];
    for j in 0..LANES / 4 {
        quarter[j] = half[j] + half[j + LANES / 4];
    }
    (quarter[0] + quarter[2]) + (quarter[1] + quarter[3])
}

#[cfg(test)]
mod tests {
    use super::*;

    const FORMATS: [Format; 2] = [Format::Q4_1, Format::Q8_0];

    /// Weights and input of one small layer, with codes, scales and minimums of every kind.
    fn layer(format: Format, m: usize, k: usize, n: usize) -> (Vec<u8>, Vec<f32>, Vec<f32>) {
        let mut state = 0x2545_f491u32;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let codes = (0..n * k / BLOCK * format.code_bytes())
            .map(|_| next() as u8)
            .collect();
        let sm = (0..n * k / BLOCK * format.scales())
            .map(|_| (next() % 2001) as f32 / 1000.0 - 1.0)
            .collect();
        let x = (0..m * k)
            .map(|_| (next() % 4001) as f32 / 1000.0 - 2.0)
            .collect();
        (codes, sm, x)
    }

    /// The product in f64 from the weights' definition.
    fn reference(
        format: Format,
        (codes, sm, x): (&[u8], &[f32], &[f32]),
        m: usize,
        k: usize,
        n: usize,
    ) -> Vec<f64> {
        let mut y = vec![0.0; m * n];
        for r in 0..m {
            for c in 0..n {
                let mut acc = 0.0f64;
                for i in 0..k {
                    let (b, j) = (i / BLOCK, i % BLOCK);
                    let block = c * k / BLOCK + b;
                    let base = block * format.scales();
                    let weight = match format {
                        Format::Q4_1 => {
                            let byte = codes[block * BLOCK / 2 + j % (BLOCK / 2)];
                            let q = if j < BLOCK / 2 { byte & 15 } else { byte >> 4 };
                            sm[base] as f64 * q as f64 + sm[base + 1] as f64
                        }
                        Format::Q8_0 => sm[base] as f64 * (codes[block * BLOCK + j] as i8) as f64,
                    };
                    acc += weight * x[r * k + i] as f64;
                }
                y[r * n + c] = acc;
            }
        }
        y
    }

    /// The kernel's products of one layer, its input prepared as `compute_checked` prepares it.
    fn run(
        kernel: Kernel,
        (format, activations): (Format, Activations),
        (codes, sm, x): (&[u8], &[f32], &[f32]),
        m: usize,
        k: usize,
        n: usize,
    ) -> Vec<f32> {
        let w = Weights {
            format,
            codes,
            scale_min: sm,
            blocks: k / BLOCK,
        };
        let input = Input::prepare(x, m, activations, kernel);
        let mut y = vec![0.0; m * n];
        kernel.columns(&w, &input.rows(x, m), 0..n, &mut y, &mut Vec::new());
        y
    }

    /// Q8_1's definition, value by value in f64: the scale, the codes (ties to even), and the
    /// rounded value within half a step of the input.
    fn q8_1_round_trip(x: &[f32]) -> Vec<f32> {
        x.chunks_exact(BLOCK)
            .flat_map(|b| {
                let amax = b.iter().fold(0.0f64, |a, v| a.max(v.abs() as f64));
                let d = amax / 127.0;
                b.iter().map(move |&v| match amax {
                    0.0 => 0.0,
                    _ => ((v as f64 * 127.0 / amax).round_ties_even() * d) as f32,
                })
            })
            .collect()
    }

    #[test]
    fn q8_1_blocks_follow_their_definition() {
        let (_, _, mut x) = layer(Format::Q4_1, 1, 128, 1);
        x[32..64].fill(0.0); // a block of zeros
                             // A block whose scale is 1, with two ties.
        x[64..96].fill(0.25);
        (x[64], x[65], x[66]) = (127.0, 2.5, -3.5);
        let q8 = Q8Rows::quantise(&x);
        assert_eq!(
            (q8.scale(2), &q8.codes[64..68]),
            (1.0, &[127, 2, -4, 0][..])
        );
        let want = q8_1_round_trip(&x);
        let got = q8.dequantised();
        for (i, ((g, w), v)) in got.iter().zip(&want).zip(&x).enumerate() {
            assert!(
                (g - w).abs() <= 1e-6 * w.abs().max(1.0),
                "value {i}: {g} against {w}"
            );
            let step = q8.scale(i / BLOCK);
            assert!(
                (g - v).abs() <= 0.5 * step * (1.0 + 1e-5),
                "value {i}: {g} for {v}"
            );
        }
        assert_eq!(q8.scale(1), 0.0);
        assert!(q8.codes.iter().all(|&c| c >= -127));
        for (b, s) in q8.sums().iter().enumerate() {
            let exact: f32 = got[b * BLOCK..(b + 1) * BLOCK].iter().sum();
            assert!((s - exact).abs() <= 1e-5 * (1.0 + exact.abs()), "block {b}");
        }
        x[100] = f32::NAN;
        let q8 = Q8Rows::quantise(&x);
        assert!(q8.scale(3).is_nan() && q8.sums()[3].is_nan());
        assert!((0..3).all(|b| q8.scale(b).is_finite()));
    }

    #[test]
    fn q8_1_blocks_are_the_same_in_every_instruction_set() {
        let (_, _, mut x) = layer(Format::Q4_1, 3, 256, 1);
        x[40..72].fill(0.0);
        x[100] = f32::NAN;
        x[200] = f32::INFINITY;
        x[300..332].iter_mut().for_each(|v| *v *= 1e-30);
        let mut portable = Q8Rows {
            codes: vec![0; x.len()],
            scale_sum: vec![0.0; 2 * x.len() / BLOCK],
        };
        portable.quantise_portable(&x);
        let detected = Q8Rows::quantise(&x);
        assert_eq!(detected.codes, portable.codes);
        let differ = |a: &[f32], b: &[f32]| {
            assert_eq!(a.len(), b.len());
            a.iter()
                .zip(b)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count()
        };
        assert_eq!(differ(&detected.scale_sum, &portable.scale_sum), 0);
        let mut values = vec![7.0; 5];
        let sums = Q8Rows::round_trip(&x, &mut values);
        assert_eq!(differ(&values, &portable.dequantised()), 0, "values");
        assert_eq!(differ(&sums, &portable.sums()), 0, "sums");
    }

    /// With Q8_1 activations every kernel computes the Q4_1 product of the rounded input, and
    /// the fused ones give the portable form's bits. 3, 7 and 18 blocks: AVX-512 takes four
    /// blocks at a time, then pairs, then one block padded, and four weight rows (7 = 4 + 3).
    #[test]
    fn q8_1_products_are_the_products_of_the_rounded_rows() {
        let n = 7;
        for (m, k) in [(1, 96), (3, 96), (1, 224), (1, 576)] {
            let (codes, sm, x) = layer(Format::Q4_1, m, k, n);
            let rounded = q8_1_round_trip(&x);
            let want = reference(Format::Q4_1, (&codes, &sm, &rounded), m, k, n);
            let portable = run(
                Kernel::Portable,
                (Format::Q4_1, Activations::Q8_1),
                (&codes, &sm, &x),
                m,
                k,
                n,
            );
            for kernel in kernels() {
                let got = run(
                    kernel,
                    (Format::Q4_1, Activations::Q8_1),
                    (&codes, &sm, &x),
                    m,
                    k,
                    n,
                );
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()),
                        "{kernel:?}, m = {m}: {g} against {w}"
                    );
                }
                #[cfg(target_arch = "x86_64")]
                if kernel == Kernel::Unfused {
                    continue;
                }
                if m == 1 {
                    assert_eq!(got, portable, "{kernel:?}");
                }
            }
        }
    }

    #[test]
    fn activations_name_what_is_expected() {
        let parse = Activations::parse;
        assert_eq!(parse(Format::Q4_1, None), Ok(Activations::F32));
        assert_eq!(parse(Format::Q4_1, Some("f32")), Ok(Activations::F32));
        assert_eq!(parse(Format::Q4_1, Some("q8_1")), Ok(Activations::Q8_1));
        assert_eq!(parse(Format::Q8_0, Some("f32")), Ok(Activations::F32));
        let e = parse(Format::Q4_1, Some("int8")).unwrap_err();
        assert!(e.contains("`activations`") && e.contains("\"q8_1\""), "{e}");
        let e = parse(Format::Q8_0, Some("q8_1")).unwrap_err();
        assert!(
            e.contains("`activations`") && e.contains("only \"f32\""),
            "{e}"
        );
    }

    /// Every kernel this CPU runs.
    fn kernels() -> Vec<Kernel> {
        let mut all = vec![Kernel::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            all.push(Kernel::Unfused);
            if Kernel::detect() != Kernel::Unfused {
                all.push(Kernel::Avx2Fma);
            }
            if Kernel::detect() == Kernel::Avx512 {
                all.push(Kernel::Avx512);
            }
        }
        all
    }

    #[test]
    fn products_match_the_formats_definitions_for_one_and_several_rows() {
        let (k, n) = (96, 7);
        for (kernel, format) in kernels().into_iter().flat_map(|k| FORMATS.map(|f| (k, f))) {
            for m in [1, 3] {
                let (codes, sm, x) = layer(format, m, k, n);
                let want = reference(format, (&codes, &sm, &x), m, k, n);
                let got = run(
                    kernel,
                    (format, Activations::F32),
                    (&codes, &sm, &x),
                    m,
                    k,
                    n,
                );
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()),
                        "{kernel:?}, {format:?}, m = {m}: {g} against {w}"
                    );
                }
            }
        }
    }

    /// The fused kernels give the portable form's bits; `Unfused` rounds differently and is
    /// held to the definition above.
    #[test]
    fn every_fused_instruction_set_gives_the_same_bits() {
        let (m, n) = (2, 5);
        for (format, k) in FORMATS.into_iter().flat_map(|f| [(f, 64), (f, 576)]) {
            let (codes, sm, x) = layer(format, m, k, n);
            let portable = run(
                Kernel::Portable,
                (format, Activations::F32),
                (&codes, &sm, &x),
                m,
                k,
                n,
            );
            let one_row = run(
                Kernel::Portable,
                (format, Activations::F32),
                (&codes, &sm, &x[..k]),
                1,
                k,
                n,
            );
            #[cfg(target_arch = "x86_64")]
            let fused = kernels().into_iter().filter(|k| *k != Kernel::Unfused);
            #[cfg(not(target_arch = "x86_64"))]
            let fused = kernels().into_iter();
            for kernel in fused {
                let several = run(
                    kernel,
                    (format, Activations::F32),
                    (&codes, &sm, &x),
                    m,
                    k,
                    n,
                );
                assert_eq!(several, portable, "{kernel:?}, {format:?}, K {k}");
                let one = run(
                    kernel,
                    (format, Activations::F32),
                    (&codes, &sm, &x[..k]),
                    1,
                    k,
                    n,
                );
                assert_eq!(one, one_row, "{kernel:?}, {format:?}, K {k}");
            }
        }
    }

    #[test]
    fn shapes_that_do_not_fit_are_named() {
        let q4 = |x: &[i64], c: &[i64], s: &[i64]| Shapes::check(Format::Q4_1, x, c, s);
        let e = q4(&[1, 40], &[3, 1, 16], &[3, 1, 2]).unwrap_err();
        assert!(e.contains("`x`") && e.contains("multiple of 32"), "{e}");
        let e = q4(&[1, 64], &[3, 1, 16], &[3, 2, 2]).unwrap_err();
        assert!(e.contains("`codes`") && e.contains("u8 [N, 2, 16]"), "{e}");
        let e = q4(&[1, 64], &[3, 2, 16], &[3, 1, 2]).unwrap_err();
        assert!(e.contains("`scale_min`") && e.contains("[3, 2, 2]"), "{e}");
        let s = q4(&[2, 5, 64], &[3, 2, 16], &[3, 2, 2]).unwrap();
        assert_eq!((s.m, s.k, s.n), (10, 64, 3));

        let q8 = |x: &[i64], c: &[i64], s: &[i64]| Shapes::check(Format::Q8_0, x, c, s);
        let e = q8(&[1, 64], &[3, 2, 16], &[3, 2]).unwrap_err();
        assert!(e.contains("`codes`") && e.contains("i8 [N, 2, 32]"), "{e}");
        let e = q8(&[1, 64], &[3, 2, 32], &[3, 2, 2]).unwrap_err();
        assert!(e.contains("`scales`") && e.contains("[3, 2]"), "{e}");
        let s = q8(&[4, 64], &[5, 2, 32], &[5, 2]).unwrap();
        assert_eq!((s.m, s.k, s.n), (4, 64, 5));
    }

    /// A measurement, run by hand: each kernel this CPU runs on the decoder's layer shapes (one
    /// token through the gate and up projection, through the down projection and through the
    /// Q8_0 output layer; one token through a Q4_1 matrix larger than the caches, 32 gate and up
    /// projections' worth; and a 160-token prompt), median of 9 timed runs after one warm-up,
    /// printed in milliseconds:
    /// `cargo test --release -p aeronav-core --lib gguf_kernels::tests::kernel_times -- --ignored --nocapture`.
    /// The kernels' outputs are held to each other meanwhile.
    #[test]
    #[ignore]
    fn kernel_times() {
        for (format, m, k, n) in [
            (Format::Q4_1, 1, 576, 3072),
            (Format::Q4_1, 1, 1536, 576),
            (Format::Q8_0, 1, 576, 49152),
            (Format::Q4_1, 1, 576, 98304),
            (Format::Q4_1, 160, 576, 768),
        ] {
            let (codes, sm, x) = layer(format, m, k, n);
            let w = Weights {
                format,
                codes: &codes,
                scale_min: &sm,
                blocks: k / BLOCK,
            };
            let (mut y, mut tile) = (vec![0.0; m * n], Vec::new());
            // The first kernel's output of each kind of activations, to hold the others to.
            let mut firsts: Vec<(Activations, Vec<f32>)> = Vec::new();
            let mut runs: Vec<_> = kernels()
                .into_iter()
                .map(|k| (k, Activations::F32))
                .collect();
            if format == Format::Q4_1 && m == 1 {
                runs.extend(kernels().into_iter().map(|k| (k, Activations::Q8_1)));
            }
            for (kernel, activations) in runs {
                let mut times: Vec<f64> = (0..10)
                    .map(|_| {
                        // The input's preparation counts: the operator does it on every call.
                        let t = std::time::Instant::now();
                        let input = Input::prepare(&x, m, activations, kernel);
                        kernel.columns(&w, &input.rows(&x, m), 0..n, &mut y, &mut tile);
                        t.elapsed().as_secs_f64() * 1e3
                    })
                    .skip(1)
                    .collect();
                times.sort_by(f64::total_cmp);
                let activations_name = activations.attribute();
                println!(
                    "{format:?}, M {m}, K {k}, N {n}: {kernel:?}, {activations_name} activations {:.3} ms",
                    times[times.len() / 2]
                );
                match firsts.iter().find(|(a, _)| *a == activations) {
                    None => firsts.push((activations, y.clone())),
                    Some((_, want)) => {
                        // Against the largest output: Q8_0's wide codes make the terms of an
                        // output that cancels to near 0 far larger than it.
                        let scale = want.iter().fold(1.0f32, |a, w| a.max(w.abs()));
                        for (g, w) in y.iter().zip(want) {
                            assert!((g - w).abs() <= 1e-5 * scale, "{kernel:?}: {g} against {w}");
                        }
                    }
                }
            }
        }
    }

    /// One token's products of the default decoder's four layer shapes on one thread, with the
    /// weights in the caches (the same call repeated) and out of them (64 MiB written before each
    /// call, as the rest of a token does between two reads of a layer), medians of 50 calls, printed
    /// (the products are held to be the same both ways):
    /// `cargo test --release -p aeronav-core --lib gguf_kernels::tests::warm_and_cold_products -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn warm_and_cold_products() {
        let mut evict = vec![0u8; 64 << 20];
        let kernel = Kernel::detect();
        for (k, n) in [(576, 576), (576, 960), (576, 3072), (1536, 576)] {
            let (codes, sm, x) = layer(Format::Q4_1, 1, k, n);
            let w = Weights {
                format: Format::Q4_1,
                codes: &codes,
                scale_min: &sm,
                blocks: k / BLOCK,
            };
            let (mut warm_y, mut cold_y, mut tile) = (vec![0.0; n], vec![0.0; n], Vec::new());
            let mut call = |y: &mut [f32]| {
                let t = std::time::Instant::now();
                let input = Input::prepare(&x, 1, Activations::Q8_1, kernel);
                kernel.columns(&w, &input.rows(&x, 1), 0..n, y, &mut tile);
                t.elapsed().as_secs_f64() * 1e6
            };
            let median = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let warm = median((0..50).map(|_| call(&mut warm_y)).collect());
            let cold = median(
                (0..50u8)
                    .map(|i| {
                        evict
                            .iter_mut()
                            .step_by(64)
                            .for_each(|b| *b = b.wrapping_add(i));
                        call(&mut cold_y)
                    })
                    .collect(),
            );
            assert_eq!(
                warm_y, cold_y,
                "K {k}, N {n}: the same products out of the caches"
            );
            let bytes = codes.len() + 4 * sm.len();
            println!(
                "K {k}, N {n} ({} KiB of weights), {kernel:?}, q8_1 activations: in the caches {warm:.1} us, \
                 out of them {cold:.1} us ({:.1} GB/s)",
                bytes >> 10,
                bytes as f64 / cold / 1e3
            );
        }
    }
}
