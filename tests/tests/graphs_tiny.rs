//! The tiny bundle's graphs through the real ONNX Runtime: encoders, contract checks on inputs.

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::encoders::{TextEncoder, VisionEncoder};
use aeronav_core::image::ImageView;
use aeronav_core::Tensor;
use aeronav_tests::tiny_bundle;

fn load_tiny() -> aeronav_core::bundle::LoadedBundle {
    Bundle::open(tiny_bundle())
        .unwrap()
        .load(&LoadOptions::default())
        .unwrap()
}

fn checkerboard(w: usize, h: usize, phase: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let on = ((x / 8 + y / 8 + phase) % 2) as u8;
            v.extend_from_slice(&[on * 200, 40, 255 - on * 200]);
        }
    }
    v
}

#[test]
fn vision_encoder_gives_projected_tokens_that_depend_on_the_image() {
    let loaded = load_tiny();
    let mut enc = VisionEncoder::new(&loaded, "vision", true).unwrap();
    let a = checkerboard(64, 48, 0);
    let b = checkerboard(64, 48, 1);
    let ta = enc.encode(&ImageView::packed(64, 48, &a).unwrap()).unwrap();
    let ta2 = enc.encode(&ImageView::packed(64, 48, &a).unwrap()).unwrap();
    let tb = enc.encode(&ImageView::packed(64, 48, &b).unwrap()).unwrap();
    assert_eq!(ta.shape, vec![1, 16, 16]);
    assert_eq!(ta, ta2, "same image, same tokens");
    let diff: f32 = ta
        .as_f32()
        .unwrap()
        .iter()
        .zip(tb.as_f32().unwrap())
        .map(|(x, y)| (x - y).abs())
        .sum();
    assert!(
        diff > 1e-2,
        "different images should give different tokens (diff {diff})"
    );
}

#[test]
fn wrong_input_shape_and_dtype_are_named_before_onnx_runtime_runs() {
    let loaded = load_tiny();
    let vision = loaded.graph("vision").unwrap();
    let wrong = Tensor::f32([1, 3, 16, 32], vec![0.0; 3 * 16 * 32]);
    let e = vision
        .run(&[("pixel_values", &wrong)])
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "role vision: input `pixel_values`: expected shape [batch, 3, 32, 32], found shape [1, 3, 16, 32]"
    );
    let ids = Tensor::i64([1, 3, 32, 32], vec![0; 3 * 32 * 32]);
    let e = vision
        .run(&[("pixel_values", &ids)])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("expected dtype float32, found dtype int64"),
        "{e}"
    );
    let e = vision.run(&[]).unwrap_err().to_string();
    assert!(
        e.contains(
            "input `pixel_values`: expected a float32 tensor [batch, 3, 32, 32], found nothing"
        ),
        "{e}"
    );

    let sta = loaded.graph("sta").unwrap();
    let q = Tensor::f32([2, 4, 16], vec![0.0; 128]);
    let ctx = Tensor::f32([3, 5, 16], vec![0.0; 240]);
    let mask = Tensor::f32([3, 3, 5], vec![1.0; 45]);
    let step = Tensor::i64([3, 1], vec![0, 1, 2]);
    let e = sta
        .run(&[
            ("query", &q),
            ("context", &ctx),
            ("context_mask", &mask),
            ("step_index", &step),
        ])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(
            "input `context`: expected dimension `steps` = 2 as in the other inputs, found 3"
        ),
        "{e}"
    );
}

#[test]
fn sta_masks_out_cells_per_radius() {
    // Radius 0 sees only cell 0; radius 1 sees cells 0..3. Changing cell 2 must leave radius 0's
    // tokens alone and change radius 1's.
    let loaded = load_tiny();
    let sta = loaded.graph("sta").unwrap();
    let q = Tensor::f32(
        [1, 2, 16],
        (0..32).map(|i| (i as f32 * 0.1).sin()).collect(),
    );
    let mut ctx_data: Vec<f32> = (0..4 * 16).map(|i| (i as f32 * 0.37).cos()).collect();
    let mask = vec![1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0];
    let run = |ctx: &[f32]| {
        let ctx = Tensor::f32([1, 4, 16], ctx.to_vec());
        let m = Tensor::f32([1, 3, 4], mask.clone());
        let step = Tensor::i64([1, 1], vec![3]);
        sta.run(&[
            ("query", &q),
            ("context", &ctx),
            ("context_mask", &m),
            ("step_index", &step),
        ])
        .unwrap()
        .remove("history")
        .unwrap()
    };
    let before = run(&ctx_data);
    assert_eq!(before.shape, vec![1, 6, 16]);
    ctx_data[2 * 16 + 5] += 10.0;
    let after = run(&ctx_data);
    let radius = |t: &Tensor, r: usize| t.as_f32().unwrap()[r * 32..(r + 1) * 32].to_vec();
    let max_diff = |a: Vec<f32>, b: Vec<f32>| {
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(
        max_diff(radius(&before, 0), radius(&after, 0)) < 1e-5,
        "masked cell reached radius 0"
    );
    assert!(
        max_diff(radius(&before, 1), radius(&after, 1)) > 1e-4,
        "radius 1 should see cell 2"
    );
}

#[test]
fn text_encoder_embeddings_are_unit_length_and_distinguish_sentences() {
    let loaded = load_tiny();
    let enc = TextEncoder::new(&loaded).unwrap();
    let a = enc.embed("fly to the red roof past the pond").unwrap();
    let b = enc.embed("turn left at the green park").unwrap();
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm(&a) - 1.0).abs() < 1e-5 && (norm(&b) - 1.0).abs() < 1e-5);
    let cos: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    assert!(cos < 0.999, "cosine {cos}");
    let long = "fly ".repeat(500);
    assert_eq!(enc.count_tokens(&long).unwrap(), 502);
    assert_eq!(
        enc.encode(&long).unwrap().tokens,
        128,
        "truncated to the tokenizer's max_length"
    );
    // Counting and encoding share one tokenizer, truncated only while it encodes.
    assert_eq!(
        enc.count_tokens(&long).unwrap(),
        502,
        "counted after encoding"
    );
    assert_eq!(enc.encode("fly").unwrap().tokens, 3);
}

#[test]
fn images_encoded_in_smaller_calls_give_the_same_tokens_bit_for_bit() {
    let loaded = load_tiny();
    let pixels: Vec<Vec<u8>> = (0..5).map(|k| checkerboard(40, 40, k)).collect();
    let images: Vec<ImageView<'_>> = pixels
        .iter()
        .map(|p| ImageView::packed(40, 40, p).unwrap())
        .collect();
    let mut one_batch = VisionEncoder::new(&loaded, "vision", true).unwrap();
    let whole = one_batch.encode_batch(&images).unwrap();
    assert_eq!(whole.shape, vec![5, 16, 16]);
    for per_call in [1, 2, 3] {
        let mut enc = VisionEncoder::new(&loaded, "vision", true)
            .unwrap()
            .with_images_per_call(per_call);
        assert_eq!(
            enc.encode_batch(&images).unwrap(),
            whole,
            "{per_call} image(s) per call"
        );
    }
    let err = one_batch.encode_batch(&[]).unwrap_err().to_string();
    assert!(err.contains("at least one image"), "{err}");
}

#[test]
fn an_output_read_in_place_is_the_copied_output_and_an_unknown_one_is_named() {
    let loaded = load_tiny();
    let vision = loaded.graph("vision").unwrap();
    let pixels = Tensor::f32(
        [2, 3, 32, 32],
        (0..2 * 3 * 32 * 32)
            .map(|i| (i as f32 * 0.01).sin())
            .collect(),
    );
    let copied = vision
        .run(&[("pixel_values", &pixels)])
        .unwrap()
        .remove("tokens")
        .unwrap();
    let inputs = [("pixel_values", aeronav_core::tensor::Input::Tensor(&pixels))];
    let in_place = vision
        .run_then(&inputs, "tokens", |shape, data| {
            Ok(Tensor::f32(shape.to_vec(), data.to_vec()))
        })
        .unwrap();
    assert_eq!(in_place, copied);
    let e = vision
        .run_then(&inputs, "embeddings", |_, _| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("running role vision") && e.contains("output `embeddings` missing"),
        "{e}"
    );
}
