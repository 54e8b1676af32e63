//! Image bytes as Hugging Face `datasets.Image` stores them in parquet: PNG (what LeRobot writes) and JPEG
//! (also common in published datasets) are decoded; PNG is written.

use anyhow::{bail, Context};

use crate::episode::RgbImage;

pub fn encode_png(image: &RgbImage) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, image.width, image.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&image.rgb)?;
    }
    Ok(out)
}

/// Decodes PNG or JPEG bytes to RGB8 (grey and alpha are converted; 16-bit PNG is reduced to 8 bits).
pub fn decode(bytes: &[u8]) -> anyhow::Result<RgbImage> {
    if bytes.starts_with(b"\x89PNG") {
        decode_png(bytes)
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        decode_jpeg(bytes)
    } else {
        bail!("image bytes are neither PNG nor JPEG (first bytes {:02x?})", &bytes[..bytes.len().min(4)])
    }
}

fn decode_png(bytes: &[u8]) -> anyhow::Result<RgbImage> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().context("PNG header")?;
    let mut buf = vec![0; reader.output_buffer_size().context("PNG too large")?];
    let frame = reader.next_frame(&mut buf).context("PNG data")?;
    let (w, h) = (frame.width, frame.height);
    let pixels = &buf[..frame.buffer_size()];
    let rgb = match frame.color_type {
        png::ColorType::Rgb => pixels.to_vec(),
        png::ColorType::Rgba => pixels.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        png::ColorType::Grayscale => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => pixels.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
        png::ColorType::Indexed => bail!("indexed PNG was not expanded"),
    };
    RgbImage::new(w, h, rgb)
}

fn decode_jpeg(bytes: &[u8]) -> anyhow::Result<RgbImage> {
    let mut decoder = jpeg_decoder::Decoder::new(bytes);
    let pixels = decoder.decode().context("JPEG data")?;
    let info = decoder.info().context("JPEG header")?;
    let rgb = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => pixels,
        jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        other => bail!("JPEG pixel format {other:?} is not supported"),
    };
    RgbImage::new(u32::from(info.width), u32::from(info.height), rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_and_junk_is_refused() {
        let rgb: Vec<u8> = (0..5 * 3 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let image = RgbImage::new(5, 3, rgb).unwrap();
        let bytes = encode_png(&image).unwrap();
        assert_eq!(decode(&bytes).unwrap(), image);
        assert!(decode(b"GIF89a").unwrap_err().to_string().contains("neither PNG nor JPEG"));
        assert!(decode(&bytes[..20]).is_err());
    }
}
