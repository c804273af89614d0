//! The writer against event files written by TensorFlow's and PyTorch's own writers.

use super::proto::{self, Event, Value, What};
use super::record::{read_records, write_record};
use super::*;

fn fixture(name: &str) -> PathBuf {
    crate::test_support::manifest_dir().join("../../tests/fixtures/tensorboard").join(name)
}

#[test]
fn first_record_is_byte_identical_to_the_fixture() {
    let bytes = fs::read(fixture("header-only.tfevents")).unwrap();
    assert_eq!(bytes.len(), 40);
    let records = read_records(&bytes).unwrap();
    assert_eq!(records.len(), 1);
    let event = proto::decode_event(records[0]).unwrap();
    assert_eq!(event.what, What::FileVersion("brain.Event:2".into()));
    // Re-encode with the fixture's wall time: the same 40 bytes.
    let mut ours = Vec::new();
    write_record(&mut ours, &proto::encode_event(&Event { wall_time: event.wall_time, step: 0, what: event.what }))
        .unwrap();
    assert_eq!(ours, bytes);
}

#[test]
fn pytorch_training_log_reads_back_with_valid_crcs() {
    let events = read_events(&fixture("patchmatchnet-training.tfevents")).unwrap();
    assert_eq!(events.len(), 20);
    assert_eq!(events[0].what, What::FileVersion("brain.Event:2".into()));
    let What::Summary(values) = &events[1].what else { panic!("record 1 is not a summary") };
    assert!(matches!(&values[0], Value::Scalar { tag, value } if tag == "train/loss" && value.is_finite()));
    let What::Summary(values) = &events[15].what else { panic!("record 15 is not a summary") };
    let Value::Image { tag, image } = &values[0] else { panic!("record 15 is not an image") };
    assert_eq!((tag.as_str(), image.height, image.width, image.colorspace), ("train/ref_img", 512, 640, 3));
    assert_eq!(&image.encoded[1..4], b"PNG");
}

#[test]
fn written_scalars_and_non_square_images_read_back() {
    let dir = std::env::temp_dir().join(format!("m2depth-tb-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    let mut w = EventWriter::create(&dir).unwrap();
    w.scalar("train/loss", 1.25, 3).unwrap();
    // A 2-row × 3-column image with a distinct colour per pixel: rows and columns must stay where they are.
    let rgb: Vec<u8> = (0..6u8).flat_map(|i| [i * 40, 255 - i * 40, i]).collect();
    w.image_rgb("val/depth", 3, 2, &rgb, 7).unwrap();
    assert!(w.image_rgb("bad", 3, 3, &rgb, 7).is_err());
    w.flush().unwrap();
    let path = w.path().to_path_buf();
    assert!(path.file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."));
    drop(w);
    let events = read_events(&path).unwrap();
    assert_eq!(events.len(), 3);
    assert_eq!(events[1].step, 3);
    assert_eq!(events[1].what, What::Summary(vec![Value::Scalar { tag: "train/loss".into(), value: 1.25 }]));
    let What::Summary(values) = &events[2].what else { panic!() };
    let Value::Image { image, .. } = &values[0] else { panic!() };
    assert_eq!((image.width, image.height, events[2].step), (3, 2, 7));
    let decoded = image::load_from_memory(&image.encoded).unwrap().to_rgb8();
    assert_eq!((decoded.width(), decoded.height()), (3, 2));
    assert_eq!(decoded.as_raw(), &rgb);
    fs::remove_dir_all(&dir).unwrap();
}
