//! Device → host reads: the one way the network's library code copies a tensor back to the host.
//!
//! On a GPU every read is a copy across the bus and a wait for all the work queued before it, so the forward and
//! backward passes read only what they must, each for a reason of [`Readback`], and [`read_f32`] counts each read
//! per reason on the thread ([`readbacks`]); so does [`sorted`], since burn's sort is a read on every backend. A
//! test holds the count of a forward pass and of a training step to the listed reasons (`model`'s
//! `a_pass_reads_the_device_only_for_its_listed_inputs`), and `model`'s source check refuses a tensor read outside
//! this module in the network's code. The host kernels' copies ([`crate::dispatch`]) are not reads: they run only
//! where the tensor already lives on the host.

use std::cell::Cell;

use burn::tensor::Tensor;

thread_local! {
    static READS: Cell<[u64; Readback::COUNT]> = const { Cell::new([0; Readback::COUNT]) };
}

/// Why a tensor is read back to the host.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Readback {
    /// The batch's depth ranges `[2·B]` (min and max in one read), checked before anything runs.
    DepthRange,
    /// The batch's cameras (intrinsics and extrinsics in one read), composed into small f64 matrices on the host.
    Cameras,
    /// A precomputed prior, checked for positive finite depths before anything runs.
    PriorCheck,
    /// The DFM's relative depth with the depth ranges, turned into D_mono on the host (the asymmetric median/MAD
    /// clamp needs medians).
    PriorFromDfm,
    /// MDR's least-squares initialisation: the rank of the confidence that picks its fit pixels
    /// (`mdr.fit_fraction`), a sort ([`sorted`]); once per stage with MDR.
    ConfidenceRank,
    /// MDR's `depth_centre = "readout_median"`: the median of the read-out depth, a sort ([`sorted`]).
    DepthMedian,
}

impl Readback {
    const COUNT: usize = 6;

    /// Every reason, in declaration order.
    pub const ALL: [Readback; Self::COUNT] = [
        Self::DepthRange,
        Self::Cameras,
        Self::PriorCheck,
        Self::PriorFromDfm,
        Self::ConfidenceRank,
        Self::DepthMedian,
    ];
}

/// How many reads for `why` this thread has made since it started.
pub fn readbacks(why: Readback) -> u64 {
    READS.with(Cell::get)[why as usize]
}

/// The values of a float tensor as f32 on the host (converted from the tensor's float type), counted for `why`.
/// Panics only if the backend fails to read: a device error, not a user's input.
pub fn read_f32<const D: usize>(t: Tensor<D>, why: Readback) -> Vec<f32> {
    count(why);
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("float tensor data, converted to f32")
}

/// Several flat float tensors in one read (on a GPU each read waits for the device), as f32, each part's values
/// in its own vector; counted once for `why`.
pub fn read_f32_together<const N: usize>(parts: [Tensor<1>; N], why: Readback) -> [Vec<f32>; N] {
    let lengths = parts.each_ref().map(|t| t.dims()[0]);
    let mut rest = read_f32(Tensor::cat(parts.into(), 0), why);
    // Split from the back, so each part is one `split_off` of what is left.
    let mut out: [Vec<f32>; N] = std::array::from_fn(|_| Vec::new());
    for (slot, len) in out.iter_mut().zip(lengths).rev() {
        *slot = rest.split_off(rest.len() - len);
    }
    out
}

/// `t` sorted ascending along `dim`, counted as a read for `why`: burn's sort reads the tensor to the host and
/// sorts it there on every backend (burn-backend's default `float_sort`; cubecl has no GPU sort), so on a GPU it is
/// a read, a host sort and a write back.
pub fn sorted<const D: usize>(t: Tensor<D>, dim: usize, why: Readback) -> Tensor<D> {
    count(why);
    t.sort(dim)
}

fn count(why: Readback) {
    crate::dispatch::bump(&READS, why as usize);
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn each_read_is_counted_for_its_reason_alone() {
        let device = Device::flex();
        let t = Tensor::<2>::from_data(TensorData::new(vec![1.5f32, -2.0, 3.25, 0.0], [2, 2]), &device);
        let before = Readback::ALL.map(readbacks);
        assert_eq!(read_f32(t.clone(), Readback::Cameras), vec![1.5, -2.0, 3.25, 0.0]);
        assert_eq!(read_f32(t, Readback::Cameras), vec![1.5, -2.0, 3.25, 0.0]);
        let after = Readback::ALL.map(readbacks);
        let moved: Vec<u64> = after.iter().zip(before).map(|(a, b)| a - b).collect();
        assert_eq!(moved, vec![0, 2, 0, 0, 0, 0], "two reads for the cameras, none for any other reason");
        let rows = Tensor::<2>::from_data(TensorData::new(vec![3.0f32, 1.0, 2.0, 0.5, -1.0, 4.0], [2, 3]), &device);
        let before = readbacks(Readback::ConfidenceRank);
        let sorted_rows = read_f32(sorted(rows, 1, Readback::ConfidenceRank), Readback::PriorCheck);
        assert_eq!(sorted_rows, vec![1.0, 2.0, 3.0, -1.0, 0.5, 4.0], "ascending along each row");
        assert_eq!(readbacks(Readback::ConfidenceRank), before + 1);
        let a = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &device);
        let b = Tensor::<1>::from_data(TensorData::new(vec![3.0f32], [1]), &device);
        let c = Tensor::<1>::from_data(TensorData::new(vec![4.0f32, 5.0, 6.0], [3]), &device);
        let before = readbacks(Readback::DepthRange);
        let [a, b, c] = read_f32_together([a, b, c], Readback::DepthRange);
        assert_eq!((a, b, c), (vec![1.0, 2.0], vec![3.0], vec![4.0, 5.0, 6.0]), "each part's own values");
        assert_eq!(readbacks(Readback::DepthRange), before + 1, "one read for the three");
    }
}
