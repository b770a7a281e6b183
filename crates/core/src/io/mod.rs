//! Readers and writers: images, datasets, MAT-files, meshes.

pub mod constancy_set;
pub mod dataset;
pub mod image;
pub mod mat;
pub mod mesh;
pub mod npy;
mod png_rows;
pub mod staged;
pub mod write;

pub use dataset::{
    Dataset, Layout, LoadOptions, MaskChoice, detect_layout, find_mask, image_number, load_dataset,
    load_stack, natural_cmp, read_stack, stack_files, write_generic_dataset,
};
pub use image::{
    DecodedImage, ImageInfo, NativeImage, NativeSamples, ReadOptions, decode_image,
    encode_normal_map, linear_to_srgb, read_image, read_image_info, read_image_native, read_mask,
    read_normal_map, srgb_to_linear,
};
pub use mat::{MatArray, read_mat, read_mat_variable};
pub use mesh::{write_obj, write_ply};
pub use npy::{read_npy, read_npy_image};
pub use staged::StagedStack;
pub use write::{colourmap, write_colourmapped, write_exr, write_exr_depth, write_png, write_rgb8};

/// Reads a text file (lights, ground truth, intrinsics, fold tables).
///
/// # Errors
/// [`crate::Error::Io`] if it cannot be read; [`crate::Error::Format`]
/// for a folder, pipe or device, or naming the line and byte of the first
/// bytes that are not UTF-8; [`crate::Error::TooLarge`] for a file larger
/// than the memory limit.
pub fn read_text(path: &std::path::Path) -> crate::Result<String> {
    // Regular files only: a pipe would wait for a writer forever and a
    // device may never end (`/dev/zero`).
    let meta = std::fs::metadata(path).map_err(|e| crate::Error::io(path, e))?;
    if !meta.is_file() {
        return Err(crate::Error::format(
            path,
            "not a regular file (a folder, pipe or device); expected a text file",
        ));
    }
    crate::limits::check_memory(&path.display().to_string(), u128::from(meta.len()))?;
    let bytes = std::fs::read(path).map_err(|e| crate::Error::io(path, e))?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|b| **b == b'\n').count() + 1;
        crate::Error::format(
            path,
            format!("line {line}: not UTF-8 text (byte {at}); expected text saved as UTF-8"),
        )
    })
}
