//! QA queries over real uploads.

use crate::support::{session_csv, spawn_app};

#[tokio::test]
async fn the_rms_history_filters_paginates_and_speaks_csv() {
    let app = spawn_app().await;
    for (i, (serial, model, station)) in [
        ("A1", "MG-300", "st1"),
        ("A2", "MG-300", "st2"),
        ("B1", "MG-400", "st1"),
    ]
    .into_iter()
    .enumerate()
    {
        let r = app
            .upload_csv(
                serial,
                session_csv(10 + i as u64),
                &format!("?model={model}&station={station}&operator=op"),
            )
            .await;
        assert_eq!(r.status(), 201);
    }
    let all = app.json("/qa/rms-history").await;
    assert_eq!(all["total"], 3);
    let page = app.json("/qa/rms-history?limit=2&offset=2").await;
    assert_eq!(page["items"].as_array().unwrap().len(), 1);
    assert_eq!(page["total"], 3);
    let mg300 = app.json("/qa/rms-history?model=MG-300").await;
    let serials: Vec<_> = mg300["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["serial"].as_str().unwrap())
        .collect();
    assert_eq!(serials, ["A1", "A2"]);
    let st1_y = app.json("/qa/rms-history?station=st1&axis=y").await;
    assert_eq!(st1_y["total"], 2);
    let axes: Vec<_> = st1_y["items"][0]["axes"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    assert_eq!(axes, ["y"]);
    let none = app.json("/qa/rms-history?from=2999-01-01").await;
    assert_eq!(none["total"], 0);
    let by_serial = app.json("/qa/rms-history?serial=B1").await;
    assert_eq!(by_serial["total"], 1);

    // The history's figures are the version's.
    let versions = app.json("/devices/B1/coefficients/versions").await;
    assert_eq!(by_serial["items"][0]["axes"]["x"], versions[0]["rms"]["x"]);

    let r = app
        .client
        .get(app.api("/qa/rms-history?model=MG-300&axis=x"))
        .header("accept", "text/csv")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/csv")
    );
    let text = r.text().await.unwrap();
    let lines: Vec<_> = text.lines().collect();
    assert_eq!(lines.len(), 3, "{text}");
    assert!(lines[0].starts_with("serial,model,station,operator,version"));
    assert!(lines[1].starts_with("A1,MG-300,st1,op,1,"), "{}", lines[1]);
    assert_eq!(lines[1].split(',').nth(8), Some("x"));
    app.stop().await;
}

#[tokio::test]
async fn the_summary_groups_by_model_and_station_with_mean_median_and_p95() {
    let app = spawn_app().await;
    for i in 0..3u64 {
        app.upload_csv(&format!("S{i}"), session_csv(20 + i), "?model=M&station=st")
            .await;
    }
    app.upload_csv("T0", session_csv(30), "?model=N&station=st")
        .await;
    let history = app.json("/qa/rms-history?model=M").await;
    let mut stage2: Vec<f64> = history["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["axes"]["z"]["rms_stage2_dps"].as_f64().unwrap())
        .collect();
    stage2.sort_by(f64::total_cmp);
    let summary = app.json("/qa/summary").await;
    let groups = summary.as_array().unwrap();
    assert_eq!(groups.len(), 2);
    let m = &groups[0];
    assert_eq!(
        (
            m["model"].as_str(),
            m["station"].as_str(),
            m["versions"].as_i64(),
            m["devices"].as_i64()
        ),
        (Some("M"), Some("st"), Some(3), Some(3))
    );
    let z = &m["axes"]["z"]["rms_stage2_dps"];
    // Three values: the median is the middle one, p95 (nearest rank, ceil(2.85) = 3) the largest.
    assert_eq!(z["median"].as_f64().unwrap(), stage2[1]);
    assert_eq!(z["p95"].as_f64().unwrap(), stage2[2]);
    let mean = stage2.iter().sum::<f64>() / 3.0;
    assert!(
        (z["mean"].as_f64().unwrap() - mean).abs() <= 1e-12 * mean.abs(),
        "summation order only"
    );
    assert_eq!(groups[1]["versions"], 1);
    app.stop().await;
}

#[tokio::test]
async fn bad_qa_filters_are_400_problems() {
    let app = spawn_app().await;
    for query in [
        "?limit=0",
        "?limit=5000",
        "?offset=-1",
        "?from=yesterday",
        "?axis=w",
        "?serial=%20x",
    ] {
        let r = app.get(&format!("/qa/rms-history{query}")).await;
        assert_eq!(r.status(), 400, "{query}");
        assert_eq!(r.headers()["content-type"], "application/problem+json");
    }
    app.stop().await;
}

/// Times are parsed as times: what only looks like one (the digits and the letters of one, in
/// the wrong places, or a day that does not exist) is a 400 naming the parameter, on both
/// queries; a real instant with an offset, and a date, select by the instant.
#[tokio::test]
async fn times_that_are_not_times_are_400_naming_the_parameter() {
    let app = spawn_app().await;
    let r = app.upload_csv("T1", session_csv(31), "").await;
    assert_eq!(r.status(), 201);
    for path in ["/qa/rms-history", "/qa/summary"] {
        for (name, value) in [
            ("from", "2026-99-99T::Z"),
            ("to", "2026-02-30"),
            ("from", "2026-12-12T25:00:00Z"),
            ("to", "2026-12-12T10:00"),
        ] {
            let query = format!("{path}?{name}={value}");
            let r = app.get(&query).await;
            assert_eq!(r.status(), 400, "{query}");
            assert_eq!(r.headers()["content-type"], "application/problem+json");
            let doc: serde_json::Value = r.json().await.unwrap();
            let detail = doc["detail"].as_str().unwrap();
            assert!(
                detail.starts_with(&format!("{name} must be an RFC 3339")),
                "{query}: {detail}"
            );
            assert!(detail.contains(value), "{query}: {detail}");
        }
    }
    // The upload's creation time, in another offset, bounds it: one millisecond after it is past
    // it; a date a day ahead covers it; an offset time an hour ahead of UTC is the same instant.
    let created = app.json("/qa/rms-history").await["items"][0]["created_at"]
        .as_str()
        .unwrap()
        .to_string();
    let at: jiff::Timestamp = created.parse().unwrap();
    let in_paris = at
        .to_zoned_datetime(jiff::tz::TimeZone::fixed(jiff::tz::offset(1)))
        .strftime("%Y-%m-%dT%H:%M:%S%.3f%:z")
        .to_string();
    let count = |query: String| {
        let app = &app;
        async move { app.json(&format!("/qa/rms-history?{query}")).await["total"].clone() }
    };
    let plus = |t: &str| t.replace('+', "%2B");
    assert_eq!(count(format!("from={}", plus(&in_paris))).await, 1);
    assert_eq!(count(format!("to={}", plus(&in_paris))).await, 0);
    let later = (at + jiff::SignedDuration::from_millis(1)).to_string();
    assert_eq!(count(format!("from={later}")).await, 0);
    let tomorrow = at
        .to_zoned_datetime(jiff::tz::TimeZone::UTC)
        .date()
        .tomorrow()
        .unwrap();
    assert_eq!(count(format!("to={tomorrow}")).await, 1);
    assert_eq!(count(format!("from={tomorrow}")).await, 0);
    app.stop().await;
}
