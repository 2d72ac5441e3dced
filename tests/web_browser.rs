//! The wasm API in headless Chromium (`CHROMEDRIVER=/usr/bin/chromedriver cargo test --target wasm32-unknown-unknown --test web_browser`).
#![cfg(target_arch = "wasm32")]

mod web_common;

wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use wasm_bindgen_test::wasm_bindgen_test;

#[wasm_bindgen_test]
async fn embed_and_detect_on_a_sample() {
    web_common::embed_and_detect_on_a_sample().await;
}

#[wasm_bindgen_test]
fn triangulates_the_sample_keypoint() {
    web_common::triangulates_the_sample_keypoint();
}

#[wasm_bindgen_test]
fn cameras_match_by_exact_name_first() {
    web_common::cameras_match_by_exact_name_first();
}

#[wasm_bindgen_test]
async fn bad_input_is_an_error_and_the_module_lives_on() {
    web_common::bad_input_is_an_error_and_the_module_lives_on().await;
}

#[wasm_bindgen_test]
fn cameras_from_photos_scale_and_export() {
    web_common::cameras_from_photos_scale_and_export();
}

#[wasm_bindgen_test]
async fn tracks_keypoints_through_frames_and_refuses_bad_calls() {
    web_common::tracks_keypoints_through_frames_and_refuses_bad_calls().await;
}
