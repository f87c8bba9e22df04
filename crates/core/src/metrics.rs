//! Image metrics shared by the tests, the engines' comparisons and the lab: root-mean-square
//! error, PSNR and the largest difference, over all four premultiplied channels.
//!
//! ```
//! use sampar_core::metrics::{max_abs_error, psnr, rmse};
//! use sampar_core::output::Image;
//!
//! let a = Image::new(2, 1);
//! let mut b = Image::new(2, 1);
//! b.pixels_mut()[0] = [0.1, 0.0, 0.0, 0.0];
//! assert!((rmse(&b, &a)? - (0.01f64 / 8.0).sqrt()).abs() < 1e-7);
//! assert!((max_abs_error(&b, &a)? - 0.1).abs() < 1e-7);
//! assert_eq!(psnr(&a, &a)?, f64::INFINITY);
//! # Ok::<(), sampar_core::Error>(())
//! ```

use crate::output::Image;
use crate::{Error, Result};

fn check_same_size(a: &Image, b: &Image) -> Result<()> {
    if (a.width(), a.height()) != (b.width(), b.height()) {
        return Err(Error::InvalidSetting(format!(
            "cannot compare a {}x{} image with a {}x{} one; render both at the same size",
            a.width(),
            a.height(),
            b.width(),
            b.height()
        )));
    }
    Ok(())
}

/// Root-mean-square difference over the R, G, B and A channels of every pixel (premultiplied
/// linear values, as stored). Refuses images of different sizes.
pub fn rmse(image: &Image, reference: &Image) -> Result<f64> {
    check_same_size(image, reference)?;
    let n = 4 * image.pixels().len();
    if n == 0 {
        return Ok(0.0);
    }
    let sum: f64 = image
        .pixels()
        .iter()
        .zip(reference.pixels())
        .map(|(p, q)| {
            (0..4)
                .map(|c| (p[c] as f64 - q[c] as f64).powi(2))
                .sum::<f64>()
        })
        .sum();
    Ok((sum / n as f64).sqrt())
}

/// Peak signal-to-noise ratio in dB with peak 1 over R, G, B and A: `10 log10(1 / MSE)`;
/// infinite for identical images.
pub fn psnr(image: &Image, reference: &Image) -> Result<f64> {
    let mse = rmse(image, reference)?.powi(2);
    Ok(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    })
}

/// The largest absolute difference of any channel of any pixel.
pub fn max_abs_error(image: &Image, reference: &Image) -> Result<f64> {
    check_same_size(image, reference)?;
    Ok(image
        .pixels()
        .iter()
        .zip(reference.pixels())
        .flat_map(|(p, q)| (0..4).map(move |c| (p[c] as f64 - q[c] as f64).abs()))
        .fold(0.0, f64::max))
}
