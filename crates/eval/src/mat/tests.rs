//! The reader against hand-assembled bytes, files written by MATLAB, and the writer's round trip.

use std::path::PathBuf;

use super::*;

/// The package's folder, read at run time first: a test binary built by another checkout that shares the target
/// folder (CI's clone) still finds this checkout's files; the compile-time path is the fallback.
fn manifest_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}

/// A hand-assembled little-endian file as MATLAB writes it without compression: the scalar `Res = 0.5` whose
/// name uses the small-element format, and a 1×3 double `P = [1 2 3]` stored compactly as miUINT8.
fn hand_written_file() -> Vec<u8> {
    let mut f = vec![b' '; 116];
    f.extend_from_slice(&[0; 8]);
    f.extend_from_slice(&[0x00, 0x01, b'I', b'M']);
    // Res: flags, dims [1 1], small-element name "Res", one double.
    let mut m = Vec::new();
    m.extend_from_slice(&[6, 0, 0, 0, 8, 0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0]);
    m.extend_from_slice(&[5, 0, 0, 0, 8, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]);
    m.extend_from_slice(&[1, 0, 3, 0, b'R', b'e', b's', 0]);
    m.extend_from_slice(&[9, 0, 0, 0, 8, 0, 0, 0]);
    m.extend_from_slice(&0.5f64.to_le_bytes());
    f.extend_from_slice(&[14, 0, 0, 0, m.len() as u8, 0, 0, 0]);
    f.extend_from_slice(&m);
    // P: flags, dims [1 3], name "P", values as miUINT8 in the small-element format.
    let mut m = Vec::new();
    m.extend_from_slice(&[6, 0, 0, 0, 8, 0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0]);
    m.extend_from_slice(&[5, 0, 0, 0, 8, 0, 0, 0, 1, 0, 0, 0, 3, 0, 0, 0]);
    m.extend_from_slice(&[1, 0, 1, 0, b'P', 0, 0, 0]);
    m.extend_from_slice(&[2, 0, 3, 0, 1, 2, 3, 0]);
    f.extend_from_slice(&[14, 0, 0, 0, m.len() as u8, 0, 0, 0]);
    f.extend_from_slice(&m);
    f
}

#[test]
fn reads_a_hand_assembled_file() {
    let mat = MatFile::parse(&hand_written_file(), Path::new("hand.mat")).unwrap();
    let res = mat.get("Res").unwrap();
    assert_eq!(res.dims, vec![1, 1]);
    assert_eq!(res.data, MatData::Numeric(vec![0.5]));
    let p = mat.get("P").unwrap();
    assert_eq!(p.dims, vec![1, 3]);
    assert_eq!(p.class, MatClass::Double);
    assert_eq!(p.data, MatData::Numeric(vec![1.0, 2.0, 3.0]));
}

#[test]
fn big_endian_files_read_the_same() {
    // The first variable (bytes 128..192) in big-endian order: every tag word and i32 swapped, the
    // small-element tag swapped as one u32, the double swapped whole; byte strings stay.
    let mut be = hand_written_file();
    be.truncate(192);
    be[124..128].copy_from_slice(&[0x01, 0x00, b'M', b'I']);
    for at in [128, 132, 136, 140, 144, 148, 152, 156, 160, 164, 168, 176, 180] {
        be[at..at + 4].reverse();
    }
    be[184..192].reverse();
    let mat = MatFile::parse(&be, Path::new("be.mat")).unwrap();
    assert_eq!(mat.arrays.len(), 1);
    assert_eq!(mat.get("Res").unwrap().data, MatData::Numeric(vec![0.5]));
}

#[test]
fn compressed_and_plain_round_trip_with_column_major_3d_logicals() {
    let dir = std::env::temp_dir().join(format!("m2depth-mat-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mask: Vec<bool> = (0..2 * 3 * 4).map(|i| i % 3 == 0 || i == 7).collect();
    let file = MatFile {
        arrays: vec![
            MatArray::logical("ObsMask", vec![2, 3, 4], mask.clone()),
            MatArray::numeric("BB", vec![2, 3], vec![-10.0, 5.0, 0.25, 7.0, 100.0, 300.5]),
            MatArray::numeric("Res", vec![1, 1], vec![0.2]),
        ],
    };
    for compress in [false, true] {
        let path = dir.join(format!("obs-{compress}.mat"));
        file.write(&path, compress).unwrap();
        let back = MatFile::read(&path).unwrap();
        assert_eq!(back.get("ObsMask").unwrap().dims, vec![2, 3, 4]);
        assert_eq!(back.get("ObsMask").unwrap().data, MatData::Logical(mask.clone()));
        assert_eq!(back.get("BB").unwrap().data, file.arrays[1].data);
        assert_eq!(back.get("Res").unwrap().data, MatData::Numeric(vec![0.2]));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

fn fixture(name: &str) -> MatFile {
    let path = manifest_dir().join("testdata/mat").join(name);
    MatFile::read(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn numeric<'a>(file: &'a MatFile, name: &str) -> (&'a [usize], &'a [f64]) {
    let a = file.get(name).unwrap_or_else(|| panic!("no `{name}` in {:?}", file.arrays));
    match &a.data {
        MatData::Numeric(v) => (&a.dims, v),
        other => panic!("`{name}` is {other:?}"),
    }
}

#[test]
fn reads_files_written_by_matlab() {
    // MATLAB's reshape(1:24, [2 3 4]), big-endian plain (6.1, Solaris) and compressed (7.4, Linux).
    for name in ["test3dmatrix_6.1_SOL2.mat", "test3dmatrix_7.4_GLNX86.mat"] {
        let file = fixture(name);
        let (dims, values) = numeric(&file, "test3dmatrix");
        assert_eq!(dims, [2, 3, 4], "{name}");
        assert_eq!(values, (1..=24).map(f64::from).collect::<Vec<_>>(), "{name}");
    }
    let bools = fixture("testbool_8_WIN64.mat");
    let b = bools.get("testbools").unwrap();
    assert_eq!((b.dims.as_slice(), &b.data), ([2usize, 1].as_slice(), &MatData::Logical(vec![true, false])));
    let theta: Vec<f64> = (0..9).map(|k| std::f64::consts::FRAC_PI_4 * k as f64).collect();
    let doubles = fixture("testdouble_7.4_GLNX86.mat");
    assert_eq!(numeric(&doubles, "testdouble"), ([1usize, 9].as_slice(), theta.as_slice()));
    // 3×5, first row 1:5 and first column 1:3, column-major.
    let a = [1.0, 2.0, 3.0, 2.0, 0.0, 0.0, 3.0, 0.0, 0.0, 4.0, 0.0, 0.0, 5.0, 0.0, 0.0];
    let matrix = fixture("testmatrix_6.1_SOL2.mat");
    assert_eq!(numeric(&matrix, "testmatrix"), ([3usize, 5].as_slice(), a.as_slice()));
    let multi = fixture("testmulti_7.4_GLNX86.mat");
    assert_eq!(numeric(&multi, "a").1, a.as_slice());
    assert_eq!(numeric(&multi, "theta").1, theta.as_slice());
    for name in ["big_endian.mat", "little_endian.mat"] {
        let file = fixture(name);
        assert_eq!(numeric(&file, "floats"), ([2usize, 2].as_slice(), [2.0, 3.0, 3.0, 4.0].as_slice()), "{name}");
        let strings = file.get("strings").unwrap();
        assert_eq!((strings.class, &strings.data), (MatClass::Cell, &MatData::Unsupported), "{name}");
    }
    // A cell array is listed without values; a v7.3 (HDF5) file is refused by name.
    let cell = fixture("testcell_7.4_GLNX86.mat");
    assert!(cell.arrays.iter().any(|a| a.class == MatClass::Cell && a.data == MatData::Unsupported));
    let path = manifest_dir().join("testdata/mat/testhdf5_7.4_GLNX86.mat");
    assert!(MatFile::read(&path).unwrap_err().to_string().contains("HDF5"));
}

#[test]
fn refuses_truncated_and_foreign_files() {
    let mut f = hand_written_file();
    f.truncate(180);
    assert!(MatFile::parse(&f, Path::new("cut.mat")).is_err());
    let mut g = hand_written_file();
    g[126..128].copy_from_slice(b"XX");
    let msg = MatFile::parse(&g, Path::new("odd.mat")).unwrap_err().to_string();
    assert!(msg.contains("odd.mat") && msg.contains("endian"), "{msg}");
    assert!(MatFile::parse(b"short", Path::new("s.mat")).is_err());
}
