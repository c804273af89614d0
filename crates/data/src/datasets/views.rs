//! Samples with an explicit view set: the sparse-view protocol (paper Table IV: DTU views 22, 25, 28, each the
//! reference in turn with the other two as sources) and two-view runs, which the pair-file-driven index does not
//! offer. Same loading steps as [`MvsDataset::load`]; only the sources are given instead of chosen.

use super::MvsDataset;
use super::load::load_sources;
use crate::augment::sample_rng;
use crate::error::{OptionsError, Result};
use crate::sample::MvsSample;

impl MvsDataset {
    /// The sample of `ref_view` of `scan` with exactly `src_views` as its sources, in that order (V = 1 + their
    /// number, whatever the configured `views`). The reference must be a reference of the index (open the dataset
    /// with `views = 2` to index every reference that has a source) and every source a view of the scan's pair
    /// file. DTU training layout: the first configured light. Random draws (augmentation) are seeded like the
    /// reference's own sample.
    pub fn load_views(&self, scan: &str, ref_view: usize, src_views: &[usize]) -> Result<MvsSample> {
        let si = self
            .scans
            .iter()
            .position(|s| s.name == scan)
            .ok_or_else(|| OptionsError::UnknownScan { scan: scan.into(), root: self.config.root.clone() })?;
        let pair = self.layout_of(&self.scans[si]).pair_path(scan);
        if src_views.is_empty() || src_views.len() > 10 {
            let sources = src_views.len();
            return Err(OptionsError::SourceCount { scan: scan.into(), reference: ref_view, sources }.into());
        }
        for (i, &v) in src_views.iter().enumerate() {
            if v == ref_view || src_views[..i].contains(&v) {
                return Err(
                    OptionsError::RepeatedSource { scan: scan.into(), reference: ref_view, source_view: v }.into()
                );
            }
        }
        let index = self
            .entries
            .iter()
            .position(|e| e.scan == si && e.ref_view == ref_view)
            .ok_or_else(|| OptionsError::NotAReference { pair: pair.clone(), reference: ref_view })?;
        let in_scan =
            |v: usize| self.entries.iter().any(|e| e.scan == si && (e.ref_view == v || e.sources.contains(&v)));
        if let Some(&v) = src_views.iter().find(|&&v| !in_scan(v)) {
            return Err(OptionsError::NoSuchView { pair, view: v, reference: ref_view }.into());
        }
        let rng = sample_rng(self.config.seed, self.epoch(), index);
        load_sources(self, &self.entries[index], src_views.to_vec(), rng)
    }
}

#[cfg(test)]
mod tests {
    use crate::synth::{SynthConfig, SynthLayout, generate};
    use crate::test_support::TempDir;
    use crate::{DatasetConfig, DatasetKind, MonoPriorSource, MvsDataset};

    fn dataset(dir: &TempDir, kind: DatasetKind, layout: SynthLayout) -> MvsDataset {
        let root = dir.path().join("data");
        generate(&SynthConfig::new(layout, 1, 5, [48, 64], 7), &root).unwrap();
        let mut cfg = DatasetConfig::new(kind, &root);
        cfg.views = 2;
        cfg.size = Some([32, 64]);
        cfg.lights = vec![3];
        cfg.mono_prior = MonoPriorSource::Precomputed;
        MvsDataset::open(cfg).unwrap()
    }

    #[test]
    fn explicit_views_equal_the_indexed_sample_with_the_same_sources() {
        let dir = TempDir::new("views-same");
        let ds = dataset(&dir, DatasetKind::DtuTest, SynthLayout::DtuTest);
        let index = ds.entries().iter().position(|e| e.ref_view == 2).unwrap();
        let indexed = ds.load(index).unwrap();
        let explicit = ds.load_views("scan1", 2, &indexed.src_views).unwrap();
        assert_eq!((explicit.ref_view, &explicit.src_views), (2, &indexed.src_views));
        assert_eq!(explicit.images[1].data, indexed.images[1].data);
        assert_eq!(explicit.cameras, indexed.cameras);
        assert_eq!(explicit.mono_prior, indexed.mono_prior);
        assert_eq!(explicit.depth_gt.as_ref().map(|d| d[3].clone()), indexed.depth_gt.as_ref().map(|d| d[3].clone()));
        assert_eq!((explicit.depth_min, explicit.depth_max), (indexed.depth_min, indexed.depth_max));
    }

    #[test]
    fn explicit_views_are_exactly_the_given_ones_in_order() {
        let dir = TempDir::new("views-order");
        for (kind, layout) in [(DatasetKind::DtuTest, SynthLayout::DtuTest), (DatasetKind::Dtu, SynthLayout::Dtu)] {
            let ds = dataset(&dir, kind, layout);
            let s = ds.load_views("scan1", 4, &[1, 3, 0]).unwrap();
            assert_eq!((s.ref_view, s.src_views.as_slice(), s.views()), (4, [1, 3, 0].as_slice(), 4));
            assert_eq!(s.size(), (32, 64));
            // Each source's camera is that view's: the same as when it is the reference of its own sample.
            let own = ds.load_views("scan1", 3, &[4]).unwrap();
            assert_eq!(s.cameras[2], own.cameras[0]);
            assert_eq!(s.images[2].data, own.images[0].data);
            if kind == DatasetKind::Dtu {
                assert_eq!(s.light, Some(3));
            }
            std::fs::remove_dir_all(dir.path().join("data")).unwrap();
        }
    }

    #[test]
    fn bad_view_sets_are_refused_with_the_reason() {
        let dir = TempDir::new("views-bad");
        let ds = dataset(&dir, DatasetKind::Scene, SynthLayout::DtuTest);
        let err = |scan: &str, r: usize, s: &[usize]| ds.load_views(scan, r, s).unwrap_err().to_string();
        assert!(err("scan9", 0, &[1]).contains("scan `scan9` is not in the dataset"));
        assert!(err("scan1", 0, &[]).contains("0 source views"));
        assert!(err("scan1", 0, &[0, 1]).contains("source 0 is the reference itself"));
        assert!(err("scan1", 0, &[1, 1]).contains("source 1 is given twice"));
        let m = err("scan1", 7, &[1]);
        assert!(m.contains("scan1/pair.txt: view 7 is not a reference"), "{m}");
        let m = err("scan1", 0, &[1, 9]);
        assert!(m.contains("scan1/pair.txt: lists no view 9"), "{m}");
    }
}
