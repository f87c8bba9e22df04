//! What the DICOM reader does itself before and beside dicom-rs, so that a corrupt file is an
//! error and never a crash: [`check_structure`] walks the element structure of a file in
//! memory and refuses any length that reaches past what holds it (dicom-rs allocates what a
//! length says before reading), and [`decode_rle`] decodes RLE lossless frames with every
//! offset and run bounds-checked (dicom-rs's decoder indexes without checks).

use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry, VirtualVr};
use dicom_core::{Tag, VR};
use dicom_dictionary_std::StandardDataDictionary;

/// How deep sequences may nest (real files nest a few levels; the parser recurses).
const MAX_DEPTH: usize = 32;

/// How the data set after the file meta group is encoded.
#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    ExplicitLittle,
    ExplicitBig,
    ImplicitLittle,
}

const ITEM: Tag = Tag(0xFFFE, 0xE000);
const ITEM_END: Tag = Tag(0xFFFE, 0xE00D);
const SEQUENCE_END: Tag = Tag(0xFFFE, 0xE0DD);
const UNDEFINED: u32 = 0xFFFF_FFFF;

/// Refuses nesting deeper than [`MAX_DEPTH`].
fn check_depth(depth: usize, at: usize) -> Result<(), String> {
    if depth > MAX_DEPTH {
        return Err(format!(
            "sequences nest deeper than {MAX_DEPTH} levels at byte {at}"
        ));
    }
    Ok(())
}

/// Where a value of `len` bytes starting at `value` ends, if that is no later than `end`;
/// `what()` names the element or item for the message.
fn value_end(
    value: usize,
    len: u32,
    end: usize,
    what: impl Fn() -> String,
) -> Result<usize, String> {
    value
        .checked_add(len as usize)
        .filter(|&s| s <= end)
        .ok_or_else(|| {
            format!(
                "{} claims {len} bytes, and {} remain",
                what(),
                end.saturating_sub(value)
            )
        })
}

struct Walker<'a> {
    bytes: &'a [u8],
    /// Stop the top-level data set at Pixel Data or any later tag ([`check_header`]).
    header_only: bool,
}

/// Pixel Data: the top-level tag at which [`check_header`] stops.
const PIXEL_DATA: Tag = Tag(0x7FE0, 0x0010);

/// Where the walk of a data set ended.
enum Stop {
    /// At this byte, its end.
    End(usize),
    /// At the header of the top-level Pixel Data element (or a later tag), starting here.
    Pixels(usize),
}

impl Walker<'_> {
    fn u16_at(&self, at: usize, big: bool) -> Option<u16> {
        let b: [u8; 2] = self.bytes.get(at..at + 2)?.try_into().ok()?;
        Some(if big {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        })
    }

    fn u32_at(&self, at: usize, big: bool) -> Option<u32> {
        let b: [u8; 4] = self.bytes.get(at..at + 4)?.try_into().ok()?;
        Some(if big {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    /// The element header at `at`: tag, VR (explicit encodings), value length and where the
    /// value starts.
    fn header(
        &self,
        at: usize,
        encoding: Encoding,
    ) -> Result<(Tag, Option<VR>, u32, usize), String> {
        let big = encoding == Encoding::ExplicitBig;
        let short = || format!("the file ends inside the element header at byte {at}");
        let group = self.u16_at(at, big).ok_or_else(short)?;
        let element = self.u16_at(at + 2, big).ok_or_else(short)?;
        let tag = Tag(group, element);
        // Items and delimiters have no VR in any encoding.
        if group == 0xFFFE || encoding == Encoding::ImplicitLittle {
            let len = self.u32_at(at + 4, big).ok_or_else(short)?;
            return Ok((tag, None, len, at + 8));
        }
        let vr_bytes: [u8; 2] = self
            .bytes
            .get(at + 4..at + 6)
            .ok_or_else(short)?
            .try_into()
            .map_err(|_| short())?;
        let vr = VR::from_binary(vr_bytes);
        // An unknown VR is read as UN, as dicom-rs reads it: 2 reserved bytes and a 4-byte
        // length.
        let long = vr.is_none()
            || matches!(
                vr,
                Some(
                    VR::OB
                        | VR::OD
                        | VR::OF
                        | VR::OL
                        | VR::OV
                        | VR::OW
                        | VR::SQ
                        | VR::SV
                        | VR::UC
                        | VR::UN
                        | VR::UR
                        | VR::UT
                        | VR::UV
                )
            );
        if long {
            let len = self.u32_at(at + 8, big).ok_or_else(short)?;
            Ok((tag, vr.or(Some(VR::UN)), len, at + 12))
        } else {
            let len = self.u16_at(at + 6, big).ok_or_else(short)? as u32;
            Ok((tag, vr, len, at + 8))
        }
    }

    /// Walks the elements from `at` to `end` (or to an item delimiter when `delimited`), at
    /// nesting `depth`; returns where it stopped.
    fn data_set(
        &self,
        at: usize,
        end: usize,
        delimited: bool,
        depth: usize,
        encoding: Encoding,
    ) -> Result<usize, String> {
        match self.data_set_until(at, end, delimited, depth, encoding)? {
            Stop::End(at) | Stop::Pixels(at) => Ok(at),
        }
    }

    /// [`Walker::data_set`], saying whether it stopped at the top level's pixel data.
    fn data_set_until(
        &self,
        mut at: usize,
        end: usize,
        delimited: bool,
        depth: usize,
        encoding: Encoding,
    ) -> Result<Stop, String> {
        check_depth(depth, at)?;
        while at < end {
            let (tag, vr, len, value) = self.header(at, encoding)?;
            if self.header_only && depth == 0 && tag >= PIXEL_DATA {
                return Ok(Stop::Pixels(at));
            }
            if tag == ITEM_END {
                if !delimited {
                    return Err(format!("an item delimiter outside an item at byte {at}"));
                }
                return Ok(Stop::End(value));
            }
            let sequence = vr == Some(VR::SQ)
                || (vr.is_none()
                    && (len == UNDEFINED
                        || StandardDataDictionary
                            .by_tag(tag)
                            .is_some_and(|e| e.vr() == VirtualVr::Exact(VR::SQ))))
                || (vr == Some(VR::UN) && len == UNDEFINED);
            if len == UNDEFINED {
                if !sequence && tag != Tag(0x7FE0, 0x0010) {
                    return Err(format!(
                        "element {tag} at byte {at} has an undefined length but is not a \
                         sequence or encapsulated pixel data"
                    ));
                }
                // An undefined-length UN holds implicit VR little endian (PS3.5 6.2.2).
                let inner = if vr == Some(VR::UN) {
                    Encoding::ImplicitLittle
                } else {
                    encoding
                };
                at = self.items(value, end, depth + 1, sequence, inner)?;
                continue;
            }
            let stop = value_end(value, len, end, || format!("element {tag} at byte {at}"))?;
            if sequence {
                self.items(value, stop, depth + 1, true, encoding)?;
            }
            at = stop;
        }
        if delimited {
            return Err("the file ends inside an item (no item delimiter)".into());
        }
        Ok(Stop::End(at))
    }

    /// The items of a sequence (or the fragments of encapsulated pixel data, `data_sets`
    /// false) from `at` to `end`, or to a sequence delimiter.
    fn items(
        &self,
        mut at: usize,
        end: usize,
        depth: usize,
        data_sets: bool,
        encoding: Encoding,
    ) -> Result<usize, String> {
        check_depth(depth, at)?;
        while at < end {
            let (tag, _, len, value) = self.header(at, encoding)?;
            if tag == SEQUENCE_END {
                return Ok(value);
            }
            if tag != ITEM {
                return Err(format!("expected an item at byte {at}, found {tag}"));
            }
            if len == UNDEFINED {
                if !data_sets {
                    return Err(format!(
                        "a pixel data fragment of undefined length at byte {at}"
                    ));
                }
                at = self.data_set(value, end, true, depth + 1, encoding)?;
                continue;
            }
            let stop = value_end(value, len, end, || format!("an item at byte {at}"))?;
            if data_sets {
                self.data_set(value, stop, false, depth + 1, encoding)?;
            }
            at = stop;
        }
        Ok(at)
    }
}

/// Checks that every length in the DICOM file `bytes` (preamble, `DICM`, meta group, data
/// set) stays inside what holds it, and returns the transfer syntax UID. A deflated data set
/// is inflated (to at most `inflate_limit` bytes) and walked too.
pub fn check_structure(bytes: &[u8], inflate_limit: u64) -> Result<String, String> {
    check(bytes, inflate_limit, false).map(|(syntax, _)| syntax)
}

/// [`check_structure`] of a file's header alone: `bytes` is the file or its first bytes, and
/// the walk stops at the top-level Pixel Data element (or any later tag), which it neither
/// reads nor checks. Returns the transfer syntax and whether the walk reached Pixel Data
/// within `bytes`: where it did not, or where it failed, a prefix shorter than the file may
/// have cut the header, and more of the file tells.
pub fn check_header(bytes: &[u8], inflate_limit: u64) -> Result<(String, bool), String> {
    check(bytes, inflate_limit, true)
}

/// The transfer syntax UID of deflated explicit VR little endian, whose data set is one
/// deflate stream: a prefix of it cannot be walked, so [`check_header`] needs the whole file.
pub const DEFLATED_SYNTAX: &str = "1.2.840.10008.1.2.1.99";

/// The transfer syntax that the file meta group of `bytes` (a file or its first bytes) names,
/// where the group is whole and well formed within them.
pub fn meta_syntax(bytes: &[u8]) -> Option<String> {
    meta_group(bytes, true).ok()?.1
}

/// [`check_structure`] (`header_only` false) or [`check_header`].
fn check(bytes: &[u8], inflate_limit: u64, header_only: bool) -> Result<(String, bool), String> {
    let (at, syntax) = meta_group(bytes, header_only)?;
    let syntax = syntax.ok_or("the file meta group has no TransferSyntaxUID")?;
    let encoding = match syntax.as_str() {
        "1.2.840.10008.1.2" => Encoding::ImplicitLittle,
        "1.2.840.10008.1.2.2" => Encoding::ExplicitBig,
        _ => Encoding::ExplicitLittle,
    };
    if syntax == DEFLATED_SYNTAX {
        return check_deflated(&bytes[at..], syntax, inflate_limit, header_only);
    }
    let walker = Walker { bytes, header_only };
    let stop = walker.data_set_until(at, walker.bytes.len(), false, 0, encoding)?;
    Ok((syntax, matches!(stop, Stop::Pixels(_))))
}

/// The most a deflated file's header (everything before its Pixel Data) may inflate to: an
/// enhanced multi-frame header of thousands of frames is a few megabytes.
pub const MAX_DEFLATED_HEADER: u64 = 64 << 20;

/// [`check`] of a deflated data set (explicit VR little endian inside one deflate stream),
/// inflated as far as the walk needs and never past `inflate_limit` bytes: for the header
/// alone, in steps of four times more until the walk reaches Pixel Data (so that the pixel
/// data, however far they would inflate, are never inflated here); for the whole file, the
/// whole stream.
fn check_deflated(
    stream: &[u8],
    syntax: String,
    inflate_limit: u64,
    header_only: bool,
) -> Result<(String, bool), String> {
    use std::io::Read;
    let limit = if header_only {
        inflate_limit.min(MAX_DEFLATED_HEADER)
    } else {
        inflate_limit
    };
    let mut decoder = flate2::read::DeflateDecoder::new(stream);
    let mut out = Vec::new();
    let mut want: u64 = if header_only { 64 << 10 } else { limit + 1 };
    loop {
        let have = out.len() as u64;
        (&mut decoder)
            .take(want.saturating_sub(have))
            .read_to_end(&mut out)
            .map_err(|e| format!("its deflated data set does not inflate ({e})"))?;
        let ended = (out.len() as u64) < want;
        if out.len() as u64 > limit {
            return Err(format!(
                "its deflated {} inflates to more than {limit} bytes (a deflate bomb?)",
                if header_only { "header" } else { "data set" }
            ));
        }
        let walker = Walker {
            bytes: &out,
            header_only,
        };
        match walker.data_set_until(0, out.len(), false, 0, Encoding::ExplicitLittle) {
            Ok(Stop::Pixels(_)) => return Ok((syntax, true)),
            Ok(Stop::End(_)) if ended => return Ok((syntax, false)),
            Err(e) if ended => return Err(e),
            // The inflated bytes end inside the header: inflate on.
            _ => want = want.saturating_mul(4).min(limit + 1),
        }
    }
}

/// The file meta group of `bytes` (explicit VR little endian, group 0002, after the preamble
/// and `DICM`): where the data set starts, and the transfer syntax it names.
fn meta_group(bytes: &[u8], header_only: bool) -> Result<(usize, Option<String>), String> {
    if bytes.len() < 132 || &bytes[128..132] != b"DICM" {
        return Err("not a DICOM file (no `DICM` at byte 128)".into());
    }
    let meta = Walker { bytes, header_only };
    let mut at = 132;
    let mut syntax = None;
    while at + 4 <= bytes.len() && meta.u16_at(at, false) == Some(0x0002) {
        let (tag, _, len, value) = meta.header(at, Encoding::ExplicitLittle)?;
        let stop = value
            .checked_add(len as usize)
            .filter(|&s| s <= bytes.len() && len != UNDEFINED)
            .ok_or_else(|| format!("meta element {tag} at byte {at} claims {len} bytes"))?;
        if tag == Tag(0x0002, 0x0010) {
            syntax = Some(
                String::from_utf8_lossy(&bytes[value..stop])
                    .trim_end_matches(['\0', ' '])
                    .to_string(),
            );
        }
        at = stop;
    }
    Ok((at, syntax))
}

/// Decodes one RLE lossless frame (PS3.5 annex G) of `pixels` samples of `bytes_per_sample`
/// (1 or 2) bytes into little-endian bytes, checking every offset and run.
pub fn decode_rle(frame: &[u8], pixels: usize, bytes_per_sample: usize) -> Result<Vec<u8>, String> {
    let word = |n: usize| -> Option<u32> {
        Some(u32::from_le_bytes(
            frame.get(4 * n..4 * n + 4)?.try_into().ok()?,
        ))
    };
    let segments = word(0).ok_or("an RLE frame shorter than its 64-byte header")? as usize;
    if segments != bytes_per_sample {
        return Err(format!(
            "an RLE frame of {segments} segments, where {bytes_per_sample} byte(s) per pixel \
             need {bytes_per_sample}"
        ));
    }
    let mut out = vec![0u8; pixels * bytes_per_sample];
    for s in 0..segments {
        let start = word(1 + s).unwrap_or(0) as usize;
        let stop = if s + 1 < segments {
            word(2 + s).unwrap_or(0) as usize
        } else {
            frame.len()
        };
        if start < 64 || start > stop || stop > frame.len() {
            return Err(format!(
                "RLE segment {s} runs from byte {start} to {stop} of a {}-byte frame",
                frame.len()
            ));
        }
        // Segment 0 holds the most significant bytes: byte `bytes_per_sample - 1 - s` of each
        // little-endian sample.
        let lane = bytes_per_sample - 1 - s;
        let seg = &frame[start..stop];
        let (mut i, mut n) = (0usize, 0usize);
        while i < seg.len() && n < pixels {
            let h = seg[i] as i8;
            i += 1;
            if h >= 0 {
                let run = h as usize + 1;
                let lit = seg
                    .get(i..i + run)
                    .ok_or_else(|| format!("RLE segment {s}: a literal run past its end"))?;
                for &b in lit.iter().take(pixels - n) {
                    out[n * bytes_per_sample + lane] = b;
                    n += 1;
                }
                i += run;
            } else if h != -128 {
                let run = 1 - h as isize;
                let b = *seg
                    .get(i)
                    .ok_or_else(|| format!("RLE segment {s}: a repeat run past its end"))?;
                for _ in 0..(run as usize).min(pixels - n) {
                    out[n * bytes_per_sample + lane] = b;
                    n += 1;
                }
                i += 1;
            }
        }
        if n < pixels {
            return Err(format!(
                "RLE segment {s} holds {n} of the frame's {pixels} pixels"
            ));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dicom_core::{DataElement, PrimitiveValue};
    use dicom_dictionary_std::tags;
    use dicom_object::{FileMetaTableBuilder, InMemDicomObject};

    /// A 64 x 64 file of explicit VR little endian, 8 KiB of pixel data, as bytes.
    fn file() -> Vec<u8> {
        file_of("1.2.840.10008.1.2.1", 0)
    }

    /// [`file`] in transfer syntax `syntax`, with `padding` zero bytes of data set trailing
    /// padding (FFFC,FFFC) after the pixel data.
    fn file_of(syntax: &str, padding: usize) -> Vec<u8> {
        let mut obj = InMemDicomObject::new_empty();
        obj.put(DataElement::new(
            tags::ROWS,
            VR::US,
            PrimitiveValue::from(64u16),
        ));
        obj.put(DataElement::new(
            tags::COLUMNS,
            VR::US,
            PrimitiveValue::from(64u16),
        ));
        obj.put(DataElement::new(
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::U16(vec![7u16; 64 * 64].into()),
        ));
        if padding > 0 {
            obj.put(DataElement::new(
                dicom_core::Tag(0xFFFC, 0xFFFC),
                VR::OB,
                PrimitiveValue::from(vec![0u8; padding]),
            ));
        }
        let meta = FileMetaTableBuilder::new()
            .transfer_syntax(syntax)
            .media_storage_sop_class_uid("1.2.840.10008.5.1.4.1.1.2")
            .media_storage_sop_instance_uid("1.2.3");
        let mut bytes = Vec::new();
        obj.with_meta(meta).unwrap().write_all(&mut bytes).unwrap();
        bytes
    }

    #[test]
    fn the_header_check_stops_at_pixel_data_and_never_passes_a_cut_header() {
        let bytes = file();
        let syntax = "1.2.840.10008.1.2.1".to_string();
        assert_eq!(check_structure(&bytes, 1 << 20), Ok(syntax.clone()));
        assert_eq!(check_header(&bytes, 1 << 20), Ok((syntax.clone(), true)));
        // The header ends where Pixel Data's element starts (its tag, little endian).
        let pixels = bytes
            .windows(4)
            .rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00])
            .unwrap();
        assert!(
            bytes.len() - pixels > 8 << 10,
            "the pixel data follow the header"
        );
        // Cut inside the pixel data: the whole check refuses it, the header's passes.
        let cut = &bytes[..pixels + 100];
        assert!(check_structure(cut, 1 << 20).is_err());
        assert_eq!(check_header(cut, 1 << 20), Ok((syntax, true)));
        // Cut anywhere before the end of Pixel Data's element header: never a complete
        // header, so the reader goes on to read more of the file.
        for n in 0..pixels + 12 {
            assert!(
                !matches!(check_header(&bytes[..n], 1 << 20), Ok((_, true))),
                "a header cut at byte {n} of {pixels} passed"
            );
        }
    }

    #[test]
    fn a_deflated_header_is_inflated_only_up_to_pixel_data() {
        // 8 KiB of pixels followed by 64 MiB of zeros, which deflate to about 64 KiB.
        let bytes = file_of(DEFLATED_SYNTAX, 64 << 20);
        assert!(bytes.len() < 1 << 20, "a small file: {}", bytes.len());
        let syntax = DEFLATED_SYNTAX.to_string();
        // The whole data set is refused below its size, and passes above it.
        let whole = check_structure(&bytes, 1 << 20).unwrap_err();
        assert!(whole.contains("inflates to more than"), "{whole}");
        assert_eq!(check_structure(&bytes, 128 << 20), Ok(syntax.clone()));
        // The header alone passes under a limit that inflating the padding would pass: the
        // walk stopped at Pixel Data, so reading a folder's headers never inflates a bomb's
        // body.
        assert_eq!(check_header(&bytes, 1 << 20), Ok((syntax, true)));
    }
}
