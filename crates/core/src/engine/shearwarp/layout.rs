//! The shape of the rows the engine's loops work on, shared by the engine (`shearwarp`, its
//! bands) and its inner loops (`lanes`): kept apart from both so that neither names the other
//! for it.

use crate::datapath::kernel::MAX_TAPS;

/// Base columns per chunk: the unit of skipping and of the vector loops.
pub const CHUNK: usize = 16;
/// Edge copies on each side of a converted row, so taps need no clamp (at least `M - 1`).
pub const ROW_PAD: usize = MAX_TAPS;
