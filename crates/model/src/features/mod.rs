//! Feature extraction (paper App. A-1): the FPN on every view, the frustoconical positional encoding on the 1/8 map
//! and the side-view attention that fuses the reference view's DINOv2 tokens into every view.

pub mod attention;
pub mod fpe;
pub mod fpn;
pub mod side_view_attention;

pub use attention::AttentionKind;
pub use fpe::{FpeConfig, FpeDepth, FpePlacement, FrustoconicalEncoding, ViewDepth};
pub use fpn::{Fpn, FpnConfig, FpnLevels};
pub use side_view_attention::{SideViewAttention, SideViewAttentionConfig};
