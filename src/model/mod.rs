//! The measured object and its materials as data: the Lafortune BRDF, the lumitexel data
//! set, cameras and poses, the mesh, its texture atlas and the geometric visibility rules.

pub mod atlas;
pub mod camera;
pub mod energy;
pub mod footprint;
pub mod geometry;
pub mod ggx;
pub mod lafortune;
pub mod lumitexels;
pub mod mask;
pub mod mesh;
pub mod metal_rough;
pub mod photo;
pub mod shared;
pub mod tangents;
pub mod visibility;
