//! The MVS file formats, each with a reader and a writer. Parsers take the file's path only to name it in errors;
//! no input makes them panic (property-tested).

pub mod cam;
pub mod colmap;
pub mod image;
pub mod lists;
pub mod pair;
pub mod pfm;
