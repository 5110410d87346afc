//! A request's frame as the policy's RGB (or RGB-D) bytes: PNG of any size, or raw HWC bytes of the
//! policy's size (or of the size an `X-Frame-Size: WxH` header names), resized with a
//! triangle filter when it is not the policy's.

use super::protocol::ApiError;

/// What the body of a step request holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameBody<'a> {
    /// A PNG file.
    Png,
    /// Raw RGB bytes; `size` from the `X-Frame-Size` header when given.
    Raw {
        /// `(width, height)` named by the request.
        size: Option<(u32, u32)>,
    },
    /// Another content type (refused with 415).
    Other(&'a str),
}

impl<'a> FrameBody<'a> {
    /// From the request's `Content-Type` and `X-Frame-Size` headers.
    pub fn from_headers(
        content_type: Option<&'a str>,
        frame_size: Option<&str>,
    ) -> Result<Self, ApiError> {
        let mime = content_type.map(|c| c.split(';').next().unwrap_or("").trim());
        match mime {
            Some("image/png") => Ok(FrameBody::Png),
            Some("application/octet-stream") | None => Ok(FrameBody::Raw {
                size: frame_size.map(parse_size).transpose()?,
            }),
            Some(other) => Ok(FrameBody::Other(other)),
        }
    }
}

/// `"WxH"` as `(w, h)`.
fn parse_size(text: &str) -> Result<(u32, u32), ApiError> {
    let bad = || ApiError::bad_request(format!("X-Frame-Size {text:?}: expected WIDTHxHEIGHT"));
    let (w, h) = text.trim().split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        return Err(ApiError::bad_request(format!(
            "X-Frame-Size {w}x{h}: each side must be 1 to 8192"
        )));
    }
    Ok((w, h))
}

/// The frame in `bytes` as `side`×`side` RGB bytes, or RGB-D (depth the fourth byte of each
/// pixel) for a policy that sees depth: then a PNG must carry depth as its alpha channel.
pub fn decode(
    body: FrameBody<'_>,
    bytes: &[u8],
    side: usize,
    depth: bool,
) -> Result<Vec<u8>, ApiError> {
    let img = match body {
        FrameBody::Other(mime) => {
            return Err(ApiError::new(
                415,
                format!("content type {mime:?}: send image/png or application/octet-stream"),
            ));
        }
        FrameBody::Png => {
            let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png).map_err(
                |e| ApiError::bad_request(format!("the PNG frame does not decode: {e}")),
            )?;
            if depth && !img.color().has_alpha() {
                return Err(ApiError::bad_request(
                    "this policy sees depth: send a PNG with depth in its alpha channel, or raw \
                     RGB-D bytes",
                ));
            }
            img
        }
        FrameBody::Raw { size } => {
            let (w, h) = size.unwrap_or((side as u32, side as u32));
            let (channels, what) = if depth { (4, "RGB-D") } else { (3, "RGB") };
            let want = w as usize * h as usize * channels;
            if bytes.len() != want {
                return Err(ApiError::bad_request(format!(
                    "a raw frame of {w}x{h} {what} is {want} bytes, this one is {} \
                     (name another size with X-Frame-Size: WxH, or send a PNG)",
                    bytes.len()
                )));
            }
            let mismatch = || ApiError::bad_request("raw frame size mismatch");
            if depth {
                image::RgbaImage::from_raw(w, h, bytes.to_vec())
                    .ok_or_else(mismatch)?
                    .into()
            } else {
                image::RgbImage::from_raw(w, h, bytes.to_vec())
                    .ok_or_else(mismatch)?
                    .into()
            }
        }
    };
    Ok(if depth {
        fit(img.to_rgba8(), side).into_raw()
    } else {
        fit(img.to_rgb8(), side).into_raw()
    })
}

/// `img` resized to `side`×`side` with a triangle filter (depth is filtered like a colour).
fn fit<P: image::Pixel<Subpixel = u8> + 'static>(
    img: image::ImageBuffer<P, Vec<u8>>,
    side: usize,
) -> image::ImageBuffer<P, Vec<u8>> {
    if img.dimensions() == (side as u32, side as u32) {
        return img;
    }
    image::imageops::resize(
        &img,
        side as u32,
        side as u32,
        image::imageops::FilterType::Triangle,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: u32, h: u32) -> Vec<u8> {
        let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn a_png_of_the_policys_size_is_its_raw_bytes() {
        let raw = decode(FrameBody::Png, &png(8, 8), 8, false).unwrap();
        assert_eq!(raw.len(), 8 * 8 * 3);
        assert_eq!(&raw[3 * 9..3 * 10], &[1, 1, 7], "pixel (1, 1)");
        let same = decode(FrameBody::Raw { size: None }, &raw, 8, false).unwrap();
        assert_eq!(same, raw);
    }

    #[test]
    fn a_depth_policy_takes_rgbd_and_refuses_a_png_without_depth() {
        let rgbd: Vec<u8> = (0..8 * 8 * 4).map(|i| (i % 251) as u8).collect();
        let raw = decode(FrameBody::Raw { size: None }, &rgbd, 8, true).unwrap();
        assert_eq!(raw, rgbd);
        let img = image::RgbaImage::from_raw(8, 8, rgbd.clone()).unwrap();
        let mut png_rgba = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png_rgba, image::ImageFormat::Png)
            .unwrap();
        assert_eq!(
            decode(FrameBody::Png, png_rgba.get_ref(), 8, true).unwrap(),
            rgbd
        );
        let e = decode(FrameBody::Png, &png(8, 8), 8, true).unwrap_err();
        assert!(e.message.contains("alpha channel"), "{}", e.message);
        let e = decode(FrameBody::Raw { size: None }, &rgbd[..192], 8, true).unwrap_err();
        assert!(e.message.contains("RGB-D is 256 bytes"), "{}", e.message);
        assert_eq!(
            decode(FrameBody::Png, png_rgba.get_ref(), 4, true)
                .unwrap()
                .len(),
            64
        );
    }

    #[test]
    fn other_sizes_are_resized_and_wrong_lengths_refused() {
        assert_eq!(
            decode(FrameBody::Png, &png(32, 16), 8, false)
                .unwrap()
                .len(),
            192
        );
        let raw = vec![0u8; 4 * 2 * 3];
        let sized = FrameBody::Raw { size: Some((4, 2)) };
        assert_eq!(decode(sized, &raw, 8, false).unwrap().len(), 192);
        let e = decode(FrameBody::Raw { size: None }, &raw, 8, false).unwrap_err();
        assert_eq!(e.status, 400);
        assert!(
            e.message.contains("192 bytes, this one is 24"),
            "{}",
            e.message
        );
        let e = decode(FrameBody::Png, b"not a png", 8, false).unwrap_err();
        assert!(e.message.contains("PNG"), "{}", e.message);
        assert_eq!(
            decode(FrameBody::Other("text/plain"), b"", 8, false)
                .unwrap_err()
                .status,
            415
        );
        assert!(FrameBody::from_headers(None, Some("12by4")).is_err());
        assert_eq!(
            FrameBody::from_headers(Some("image/png; q=1"), None).unwrap(),
            FrameBody::Png
        );
    }
}
