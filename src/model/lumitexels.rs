//! The lumitexels: every BRDF sample of every texel, `r = L_o d² / I = f_r(w_i, w_o) cos_i`
//! per channel (SPEC section 1), and where those samples live.
//!
//! Lumitexels are stored flat: `offsets[t]..offsets[t + 1]` are the samples of texel `t`
//! (the atlas texel of the same index) in structure-of-arrays columns, ordered by image.
//! That is the layout the GPU consumes.
//!
//! A data set says where its samples are: always in the host columns, and in the copies
//! that backends keep on their devices ([`DeviceCopies`]), attached to the data set by the
//! resampler that made them there or by the backend's first upload. A backend finds its
//! copy through the data set it is handed, so nothing is uploaded twice and no copy can
//! be mistaken for another data set's. A data set is not changed once built (stages make
//! new ones, as `relit` does), and a clone starts with no device copy. A clone shares the
//! sample columns that do not depend on the shading normal ([`Column`]) until one side
//! writes to one.

use std::any::Any;
use std::sync::{Arc, Mutex};

/// A backend's copy of a data set on its device; the model knows its type only as `Any`.
pub type DeviceCopy = Arc<dyn Any + Send + Sync>;

/// The device copies attached to one data set (see the module documentation), and the
/// data set's identity.
pub struct DeviceCopies {
    id: u64,
    copies: Mutex<Vec<DeviceCopy>>,
}

impl Default for DeviceCopies {
    fn default() -> Self {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        DeviceCopies {
            id: NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            copies: Mutex::default(),
        }
    }
}

impl Clone for DeviceCopies {
    /// A clone is a new data set: its columns may be changed before it is used, so it
    /// starts on the host alone, with an identity of its own.
    fn clone(&self) -> Self {
        DeviceCopies::default()
    }
}

impl std::fmt::Debug for DeviceCopies {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "DeviceCopies {{ id: {}, copies: {} }}",
            self.id,
            self.lock().len()
        )
    }
}

impl DeviceCopies {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<DeviceCopy>> {
        // A panic while a copy was attached leaves the list as it was: still usable.
        self.copies.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The data set's identity: unique in the process, new for every data set built and
    /// every clone (what a backend keys work derived from the data set by).
    pub fn id(&self) -> u64 {
        self.id
    }

    /// The attached copy of type `T` that `belongs` accepts (e.g. "made on my device").
    pub fn find<T: Any + Send + Sync>(&self, belongs: impl Fn(&T) -> bool) -> Option<Arc<T>> {
        find_in(&self.lock(), belongs)
    }

    /// As [`DeviceCopies::find`]; when there is none, `make` one and attach it (once: other
    /// callers wait for it).
    pub fn find_or_attach<T: Any + Send + Sync>(
        &self,
        belongs: impl Fn(&T) -> bool,
        make: impl FnOnce() -> T,
    ) -> Arc<T> {
        let mut copies = self.lock();
        if let Some(found) = find_in(&copies, belongs) {
            return found;
        }
        let made = Arc::new(make());
        copies.push(made.clone());
        made
    }

    /// Attach a copy made elsewhere (by the resampler that wrote the samples on a device).
    pub fn attach<T: Any + Send + Sync>(&self, copy: Arc<T>) {
        self.lock().push(copy);
    }

    /// Handles to every attached copy, for work derived from the data set that reads its
    /// samples on the device (the normal fit's problems).
    pub fn share(&self) -> Vec<DeviceCopy> {
        self.lock().clone()
    }

    pub fn is_empty(&self) -> bool {
        self.lock().is_empty()
    }
}

/// The copy of type `T` among `copies` that `belongs` accepts.
pub fn find_in<T: Any + Send + Sync>(
    copies: &[DeviceCopy],
    belongs: impl Fn(&T) -> bool,
) -> Option<Arc<T>> {
    copies
        .iter()
        .filter_map(|c| c.clone().downcast::<T>().ok())
        .find(|t| belongs(t))
}

/// A column of samples that copies of a data set share until one of them writes to it
/// (copy on write): a relit copy differs from its data set only in `cos_i` and `cos_o`, so
/// it shares the other columns, 48 of 56 bytes a sample (a big scan's 30M samples: 1.4 GB
/// not copied per relighting). It reads and writes as the `Vec` it holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Column<T>(Arc<Vec<T>>);

impl<T> From<Vec<T>> for Column<T> {
    fn from(v: Vec<T>) -> Self {
        Column(Arc::new(v))
    }
}

impl<T> FromIterator<T> for Column<T> {
    fn from_iter<I: IntoIterator<Item = T>>(iter: I) -> Self {
        Column::from(iter.into_iter().collect::<Vec<T>>())
    }
}

impl<T> std::ops::Deref for Column<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.0
    }
}

impl<T: Clone> std::ops::DerefMut for Column<T> {
    /// The column to write: copied first if another data set shares it.
    fn deref_mut(&mut self) -> &mut Vec<T> {
        Arc::make_mut(&mut self.0)
    }
}

impl<'a, T> IntoIterator for &'a Column<T> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.0.iter()
    }
}

impl<T: PartialEq> PartialEq<Vec<T>> for Column<T> {
    fn eq(&self, other: &Vec<T>) -> bool {
        *self.0 == *other
    }
}

impl<T> Column<T> {
    /// Whether `other` is the same column (shared, not a copy).
    pub fn shares(&self, other: &Column<T>) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// Where a data set's samples live.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Residency {
    /// In the host columns only.
    Host,
    /// In the host columns and in at least one device copy.
    HostAndDevice,
}

/// All lumitexels of a scan, CSR over the atlas texels.
#[derive(Clone, Debug, Default)]
pub struct Lumitexels {
    /// `texels + 1` entries; texel `t` owns samples `offsets[t]..offsets[t+1]`.
    pub offsets: Vec<u32>,
    /// Per sample: the image it came from.
    pub image: Column<u32>,
    /// World-space unit directions to the light and to the camera.
    pub w_i: Column<[f32; 3]>,
    pub w_o: Column<[f32; 3]>,
    /// Local-frame quantities: `dot(n, w_i)`, `dot(n, w_o)`, `dot(w_i, w_o)`. The two
    /// that depend on the shading normal are the data set's own; the rest, shared
    /// [`Column`]s.
    pub cos_i: Vec<f32>,
    pub cos_o: Vec<f32>,
    pub cos_io: Column<f32>,
    /// `L_o d² / I` per channel.
    pub r: Column<[f32; 3]>,
    /// Per sample: the pixel footprint's spread of shading normals (rad², see
    /// [`crate::model::geometry::SampleGeometry::spread`]), written by the resamplers.
    /// Empty where the samples are of points (a BRDF measurement, a samples CSV): every
    /// sample's spread is then 0. Read it with [`Lumitexels::spread_of`].
    pub spread: Column<f32>,
    /// Copies of these samples on devices (see the module documentation).
    pub device: DeviceCopies,
}

impl Lumitexels {
    /// Where the samples live.
    pub fn residency(&self) -> Residency {
        if self.device.is_empty() {
            Residency::Host
        } else {
            Residency::HostAndDevice
        }
    }

    pub fn texel_count(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    pub fn sample_count(&self) -> usize {
        self.image.len()
    }
    pub fn range(&self, texel: usize) -> std::ops::Range<usize> {
        self.offsets[texel] as usize..self.offsets[texel + 1] as usize
    }
    pub fn samples_of(&self, texel: usize) -> usize {
        (self.offsets[texel + 1] - self.offsets[texel]) as usize
    }
    /// Sample `s`'s footprint spread (0 when the data set has none).
    #[inline]
    pub fn spread_of(&self, s: usize) -> f32 {
        self.spread.get(s).copied().unwrap_or(0.0)
    }
}

/// Summary of the samples-per-texel distribution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleCountSummary {
    pub min: usize,
    pub median: usize,
    pub max: usize,
    pub zero: usize,
    /// Share of texels with fewer than 5 samples.
    pub share_below_5: f64,
}

impl Lumitexels {
    pub fn count_summary(&self) -> SampleCountSummary {
        let mut counts: Vec<usize> = (0..self.texel_count())
            .map(|t| self.samples_of(t))
            .collect();
        if counts.is_empty() {
            return SampleCountSummary {
                min: 0,
                median: 0,
                max: 0,
                zero: 0,
                share_below_5: 0.0,
            };
        }
        counts.sort_unstable();
        SampleCountSummary {
            min: counts[0],
            median: counts[counts.len() / 2],
            max: counts[counts.len() - 1],
            zero: counts.iter().filter(|&&c| c == 0).count(),
            share_below_5: counts.iter().filter(|&&c| c < 5).count() as f64 / counts.len() as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clone_shares_its_columns_until_one_side_writes() {
        let data = Lumitexels {
            offsets: vec![0, 2],
            image: vec![0, 1].into(),
            w_i: vec![[0.0, 0.0, 1.0]; 2].into(),
            w_o: vec![[0.0, 0.0, 1.0]; 2].into(),
            cos_i: vec![1.0; 2],
            cos_o: vec![1.0; 2],
            cos_io: vec![1.0; 2].into(),
            r: vec![[0.5; 3]; 2].into(),
            spread: vec![0.0; 2].into(),
            device: Default::default(),
        };
        let mut copy = data.clone();
        assert!(copy.r.shares(&data.r) && copy.w_i.shares(&data.w_i));
        assert_ne!(
            copy.device.id(),
            data.device.id(),
            "a clone is a new data set"
        );
        copy.r[1] = [0.25; 3];
        assert!(!copy.r.shares(&data.r), "written: copied first");
        assert_eq!(data.r[1], [0.5; 3], "the original is untouched");
        assert_eq!(copy.r[1], [0.25; 3]);
        assert!(copy.w_i.shares(&data.w_i), "unwritten columns stay shared");
    }
}
