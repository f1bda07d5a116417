use super::*;
use std::time::Duration;

pub(super) fn entry(generation: i64) -> CachedActive {
    let rendered = || Rendered {
        etag: HeaderValue::from_static("\"e\""),
        body: Bytes::new(),
    };
    CachedActive {
        generation,
        version: generation,
        json: rendered(),
        binary: rendered(),
    }
}

fn served(cache: &ActiveCache, serial: &str) -> Option<i64> {
    cache.get(serial).map(|e| e.generation)
}

/// Issue 18's interleaving, step by step, on one thread: the soak's `SOAK-5: 304 for v23
/// after v24 was acknowledged`. Before the fix the last `get` answered 23.
#[test]
fn a_fetch_that_read_the_older_set_cannot_cache_it_after_a_write_was_acknowledged() {
    let cache = ActiveCache::default();
    cache.put("A", entry(22), cache.ticket());
    // 1. U24 takes its ticket.
    let u24 = cache.ticket();
    // 2. U23's change notice arrives: the entry of 22 goes.
    cache.announce("A", 23);
    assert_eq!(served(&cache, "A"), None);
    // 3. A fetcher misses, takes a fresh ticket and reads v23.
    let fetcher = cache.ticket();
    // 4. U24 commits and publishes; its 201 goes out.
    cache.publish("A", entry(24), u24);
    // 5. The fetcher's put of 23 must not be kept: 24 was acknowledged.
    assert_eq!(cache.put("A", entry(23), fetcher).generation, 23);
    let after = served(&cache, "A");
    assert!(
        after.is_none_or(|g| g >= 24),
        "served {after:?} after 24 was acknowledged"
    );
}

/// The same, when U24's own publish is refused as a whole (the feed resynced during the
/// write): its generation is still announced.
#[test]
fn a_write_whose_put_is_refused_still_refuses_older_puts() {
    let cache = ActiveCache::default();
    let u24 = cache.ticket();
    cache.invalidate_all();
    let fetcher = cache.ticket();
    cache.publish("A", entry(24), u24);
    assert_eq!(served(&cache, "A"), None, "the refused write kept nothing");
    cache.put("A", entry(23), fetcher);
    assert_eq!(served(&cache, "A"), None);
    cache.put("A", entry(24), cache.ticket());
    assert_eq!(served(&cache, "A"), Some(24));
}

#[test]
fn the_newest_generation_wins_and_a_load_from_before_an_invalidation_is_not_kept() {
    let cache = ActiveCache::default();
    cache.put("A", entry(2), cache.ticket());
    // An older state loaded by a slower reader does not replace the newer one.
    assert_eq!(cache.put("A", entry(1), cache.ticket()).generation, 2);
    assert_eq!(served(&cache, "A"), Some(2));
    // A load that began before an invalidation is served to its caller, not cached.
    let before = cache.ticket();
    cache.invalidate("A");
    assert_eq!(served(&cache, "A"), None);
    assert_eq!(cache.put("A", entry(3), before).generation, 3);
    assert_eq!(served(&cache, "A"), None);
    cache.put("A", entry(3), cache.ticket());
    cache.put("B", entry(1), cache.ticket());
    assert_eq!(served(&cache, "A"), Some(3));
    cache.invalidate_all();
    assert!(served(&cache, "A").is_none() && served(&cache, "B").is_none());
}

#[test]
fn a_refused_put_still_drops_the_older_set_it_replaces() {
    let cache = following();
    let now = Instant::now();
    cache.put_at("A", Arc::new(entry(2)), cache.ticket(), now);
    let ticket = cache.ticket();
    // The feed reconnects and finds A at 2 (read before this server's write of 3 committed):
    // every load begun before is refused, 2 is current and kept.
    cache.resync(&[("A".to_string(), 2)], now + Duration::from_secs(5));
    assert_eq!(cache.get_at("A", now).map(|e| e.generation), Some(2));
    // The write's publish of 3 is refused, and 2 is not served after 3 was committed.
    assert_eq!(
        cache
            .publish_at("A", Arc::new(entry(3)), ticket, now)
            .generation,
        3
    );
    assert!(cache.get_at("A", now).is_none());
}

#[test]
fn another_devices_announcement_does_not_refuse_a_put() {
    let cache = ActiveCache::default();
    let ticket = cache.ticket();
    cache.announce("B", 4);
    cache.publish("C", entry(7), cache.ticket());
    cache.put("A", entry(1), ticket);
    assert_eq!(served(&cache, "A"), Some(1));
}

#[test]
fn a_change_from_elsewhere_drops_older_entries_and_keeps_current_ones() {
    let cache = ActiveCache::default();
    cache.put("A", entry(5), cache.ticket());
    cache.put("B", entry(3), cache.ticket());
    let racing = cache.ticket();
    cache.announce("A", 6);
    cache.announce("B", 3);
    assert_eq!(served(&cache, "A"), None, "an older set is dropped");
    assert_eq!(served(&cache, "B"), Some(3), "a current set is kept");
    // A fetch that read generation 5 before hearing of 6 does not cache it...
    cache.put("A", entry(5), racing);
    assert_eq!(served(&cache, "A"), None);
    // ... the current one is cached, and this server's own write coming back through the
    // feed keeps it.
    cache.put("A", entry(6), cache.ticket());
    cache.announce("A", 6);
    assert_eq!(served(&cache, "A"), Some(6));
}

/// A cache following a feed that has resynced with nothing and vouches for a minute.
fn following() -> ActiveCache {
    let cache = ActiveCache::default();
    cache.follow_feed();
    cache.resync(&[], Instant::now() + Duration::from_secs(60));
    cache
}

#[test]
fn a_cache_following_a_feed_answers_nothing_before_its_first_resync_and_after_its_loss() {
    let cache = ActiveCache::default();
    cache.follow_feed();
    let now = Instant::now();
    // Loaded before the feed listens: served to its caller, not kept.
    cache.put_at("A", Arc::new(entry(1)), cache.ticket(), now);
    assert!(cache.get_at("A", now).is_none());
    cache.resync(&[("A".into(), 1)], now + Duration::from_secs(5));
    cache.put_at("A", Arc::new(entry(1)), cache.ticket(), now);
    assert_eq!(cache.get_at("A", now).map(|e| e.generation), Some(1));
    // A load begun before the loss is not kept after the next resync either.
    let before = cache.ticket();
    cache.lost();
    assert!(
        cache.get_at("A", now).is_none(),
        "nothing answered while lost"
    );
    cache.trust_until(now + Duration::from_secs(60));
    assert!(
        cache.get_at("A", now).is_none(),
        "only a resync ends the loss"
    );
    cache.resync(&[("A".into(), 1)], now + Duration::from_secs(5));
    assert_eq!(cache.get_at("A", now).map(|e| e.generation), Some(1));
    // Refused: not kept (and 1, older than what it read, is dropped).
    cache.put_at("A", Arc::new(entry(2)), before, now);
    assert!(cache.get_at("A", now).is_none());
}

#[test]
fn a_cache_whose_feed_has_not_vouched_within_its_bound_reads_through() {
    let cache = ActiveCache::default();
    cache.follow_feed();
    let t0 = Instant::now();
    let bound = Duration::from_secs(5);
    cache.resync(&[], t0 + bound);
    cache.put_at("A", Arc::new(entry(1)), cache.ticket(), t0);
    assert!(
        cache
            .get_at("A", t0 + bound - Duration::from_millis(1))
            .is_some()
    );
    assert!(cache.get_at("A", t0 + bound).is_none(), "overdue");
    // Puts are not kept while overdue either...
    cache.put_at("B", Arc::new(entry(2)), cache.ticket(), t0 + bound);
    // ... and a heartbeat vouching again makes the cache answer, an older one changes nothing.
    cache.trust_until(t0 + 2 * bound);
    cache.trust_until(t0 + bound);
    assert!(cache.get_at("A", t0 + bound).is_some());
    assert!(cache.get_at("B", t0 + bound).is_none());
}

#[test]
fn past_its_bound_the_floors_are_dropped_and_every_load_begun_before_is_refused() {
    let cache = ActiveCache::with_trust(Trust::Own, 2);
    let load_of_a = cache.ticket();
    cache.announce("A", 5);
    cache.announce("B", 6);
    // A third device: the floors are dropped, A's 5 with them.
    cache.announce("C", 7);
    cache.put("A", entry(4), load_of_a);
    assert_eq!(
        served(&cache, "A"),
        None,
        "the load from before was refused"
    );
    cache.put("A", entry(5), cache.ticket());
    assert_eq!(served(&cache, "A"), Some(5));
}
