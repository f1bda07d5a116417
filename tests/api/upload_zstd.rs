//! Sessions uploaded with `Content-Encoding: zstd` (RFC 8878), against the real server and
//! database (either backend): stored as sent and given back byte for byte, negotiated by
//! `Accept-Encoding` on download (as gzip is); bounded like gzip (the inflated-size limit, a
//! decoder window of at most 8 MiB); a frame that does not decode is a 400 with nothing stored.

use crate::support::{TestApp, assert_problem, session_csv, spawn_app, spawn_app_in};
use sha2::{Digest, Sha256};
use std::io::Write;

fn zstd(data: &[u8], level: i32) -> Vec<u8> {
    zstd::bulk::compress(data, level).unwrap()
}

/// A zstd frame of `data` with a window of 2^`window_log` bytes (long-distance matching, as
/// `zstd --long=N` makes), its size not in the header.
fn zstd_window(data: &[u8], window_log: u32) -> Vec<u8> {
    use zstd::zstd_safe::CParameter;
    let mut c = zstd::bulk::Compressor::new(3).unwrap();
    c.set_parameter(CParameter::EnableLongDistanceMatching(true))
        .unwrap();
    c.set_parameter(CParameter::WindowLog(window_log)).unwrap();
    c.set_parameter(CParameter::ContentSizeFlag(false)).unwrap();
    let mut out = Vec::new();
    let mut e = zstd::stream::write::Encoder::with_context(&mut out, c.context_mut());
    e.write_all(data).unwrap();
    e.finish().unwrap();
    out
}

async fn upload(app: &TestApp, serial: &str, encoding: &str, body: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.api(&format!("/devices/{serial}/sessions")))
        .header("content-type", "text/csv")
        .header("content-encoding", encoding)
        .body(body)
        .send()
        .await
        .unwrap()
}

async fn raw(app: &TestApp, id: &serde_json::Value, accept: Option<&str>) -> reqwest::Response {
    let mut request = app.client.get(app.api(&format!("/sessions/{id}/raw")));
    if let Some(accept) = accept {
        request = request.header("accept-encoding", accept);
    }
    let r = request.send().await.unwrap();
    assert_eq!(r.status(), 200);
    r
}

/// A refused upload left nothing: the device was never created.
async fn nothing_stored(app: &TestApp, serial: &str) {
    assert_eq!(
        app.get(&format!("/devices/{serial}")).await.status(),
        404,
        "{serial} was stored"
    );
}

#[tokio::test]
async fn a_zstd_upload_is_stored_as_sent_fits_as_plain_and_downloads_by_accept_encoding() {
    let app = spawn_app().await;
    let csv = session_csv(21);
    let sent = zstd(&csv, 19);
    let plain = app.upload_created("ZSTD-PLAIN", csv.clone()).await;
    let r = upload(&app, "ZSTD-1", "zstd", sent.clone()).await;
    assert_eq!(r.status(), 201);
    let created: serde_json::Value = r.json().await.unwrap();
    // The same session, so the same fit, figure for figure.
    assert_eq!(created["rms"], plain["rms"]);
    let id = &created["session_id"];
    let session = app.json(&format!("/sessions/{id}")).await;
    assert_eq!(session["size_bytes"], sent.len());
    assert_eq!(
        session["sha256"],
        gyrocal::hex::encode(&Sha256::digest(&sent))
    );
    assert_eq!(session["row_count"], 61 * 3 * 100);

    // Stored as sent, labelled as the client's own zstd.
    let stored = app
        .repo
        .raw_session(id.as_i64().unwrap())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(stored.stored.columns(), ("zstd", true, &sent[..]));

    // Downloads: the frame itself where zstd is accepted (or Accept-Encoding is absent), else
    // the decoded session, byte for byte.
    for accept in [None, Some("zstd"), Some("gzip, zstd;q=0.5"), Some("*")] {
        let r = raw(&app, id, accept).await;
        assert_eq!(r.headers()["content-encoding"], "zstd", "{accept:?}");
        assert_eq!(r.headers()["vary"], "accept-encoding");
        assert_eq!(r.bytes().await.unwrap().as_ref(), &sent[..], "{accept:?}");
    }
    for accept in ["gzip, deflate, br", "identity", "zstd;q=0", ""] {
        let r = raw(&app, id, Some(accept)).await;
        assert!(r.headers().get("content-encoding").is_none(), "{accept:?}");
        assert_eq!(r.headers()["content-type"], "text/csv");
        assert_eq!(r.bytes().await.unwrap().as_ref(), &csv[..], "{accept:?}");
    }

    // The same bytes again are a repeat; a refit reads the stored frame.
    let again = upload(&app, "ZSTD-1", "zstd", sent.clone()).await;
    assert_eq!(again.status(), 200);
    let refit = app
        .client
        .post(app.refit_url(&created))
        .json(&serde_json::json!({"joins": "independent"}))
        .send()
        .await
        .unwrap();
    assert_eq!(refit.status(), 201);
    app.stop().await;
}

#[tokio::test]
async fn a_gzip_upload_downloads_by_the_same_negotiation() {
    let app = spawn_app().await;
    let csv = session_csv(22);
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(&csv).unwrap();
    let sent = e.finish().unwrap();
    let r = upload(&app, "GZ-1", "gzip", sent.clone()).await;
    assert_eq!(r.status(), 201);
    let id = r.json::<serde_json::Value>().await.unwrap()["session_id"].clone();
    let r = raw(&app, &id, Some("gzip")).await;
    assert_eq!(r.headers()["content-encoding"], "gzip");
    assert_eq!(r.bytes().await.unwrap().as_ref(), &sent[..]);
    let r = raw(&app, &id, Some("zstd")).await;
    assert!(r.headers().get("content-encoding").is_none());
    assert_eq!(r.bytes().await.unwrap().as_ref(), &csv[..]);
    app.stop().await;
}

#[tokio::test]
async fn a_zstd_bomb_is_a_413_at_the_inflated_limit_with_nothing_stored() {
    // Body limit 1 MiB: the inflated limit is 2 x that, 2 MiB.
    let app = spawn_app_in(tempfile::TempDir::new().unwrap(), 1 << 20).await;
    // 64 MiB of rows of one step in one frame of some KiB.
    let mut rows = b"axis,rate_dps,gx,gy,gz\n".to_vec();
    rows.extend(b"x,1,1.0,0.0,0.0\n".repeat((64 << 20) / 16));
    let bomb = zstd(&rows, 3);
    assert!(bomb.len() < 1 << 20, "{} bytes", bomb.len());
    let r = upload(&app, "ZBOMB-1", "zstd", bomb.clone()).await;
    assert_eq!(r.status(), 413);
    let headers = r.headers().clone();
    let problem: serde_json::Value = r.json().await.unwrap();
    assert_problem(413, &headers, &problem);
    let detail = problem["detail"].as_str().unwrap();
    assert!(
        detail.contains(&format!("zstd body of {} bytes", bomb.len()))
            && detail.contains("more than 2097152 bytes"),
        "{detail}"
    );
    nothing_stored(&app, "ZBOMB-1").await;
    app.stop().await;
}

#[tokio::test]
async fn zstd_frames_that_do_not_decode_here_are_a_400_with_nothing_stored() {
    let app = spawn_app().await;
    let csv = session_csv(23);
    let mut truncated = zstd(&csv, 1);
    truncated.truncate(truncated.len() / 2);
    let mut trailing = zstd(&csv, 1);
    trailing.extend_from_slice(b"not a frame");
    let mut flipped = zstd(&csv, 1);
    // A byte of the frame header's descriptor: reserved bit set, which a decoder must refuse.
    flipped[4] |= 0x08;
    // A frame naming dictionary 7 (header descriptor 0x21: one segment, 1-byte dictionary id,
    // 1-byte content size), then one raw block of 5 bytes.
    let mut dictionary = gyrocal::ingest::ZSTD_MAGIC.to_vec();
    dictionary.extend_from_slice(&[0x21, 7, 5, 0x29, 0, 0]);
    dictionary.extend_from_slice(b"a,b\n\n");
    let cases: [(&str, Vec<u8>, &str); 6] = [
        ("ZBAD-1", truncated, "invalid zstd data"),
        ("ZBAD-2", trailing, "invalid zstd data"),
        ("ZBAD-3", flipped, "invalid zstd data"),
        ("ZBAD-4", dictionary, "dictionary 7"),
        // A window of 2^24 bytes (16 MiB), over the 8 MiB bound: refused from the header.
        ("ZBAD-5", zstd_window(&csv, 24), "window of more than 8 MiB"),
        ("ZBAD-6", csv.clone(), "does not start with a zstd frame"),
    ];
    for (serial, body, expected) in cases {
        let r = upload(&app, serial, "zstd", body).await;
        let status = r.status();
        let headers = r.headers().clone();
        let problem: serde_json::Value = r.json().await.unwrap();
        assert_eq!(status, 400, "{serial}: {problem}");
        assert_problem(400, &headers, &problem);
        let detail = problem["detail"].as_str().unwrap();
        assert!(detail.contains(expected), "{serial}: {detail}");
        nothing_stored(&app, serial).await;
    }
    // The same session at the bound's window (2^23) is taken.
    let r = upload(&app, "ZOK-1", "zstd", zstd_window(&csv, 23)).await;
    assert_eq!(r.status(), 201);
    let r = upload(&app, "ZBR-1", "br", csv).await;
    assert_eq!(r.status(), 415);
    let detail = r.json::<serde_json::Value>().await.unwrap()["detail"].clone();
    assert!(
        detail.as_str().unwrap().contains("gzip, zstd or none"),
        "{detail}"
    );
    app.stop().await;
}
