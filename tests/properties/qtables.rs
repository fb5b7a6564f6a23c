//! Q-table files.

use super::*;

pub(crate) fn shipped_qtables() -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/qtables");
    let mut out: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "qtable"))
        .map(|p| {
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect();
    out.sort();
    assert!(out.len() >= 2, "shipped Q-tables missing");
    out
}

pub(crate) fn sample_qtable() -> QTable {
    let prov = Provenance {
        user_model: "props".into(),
        hyperparameters: Hyperparameters {
            epochs: 1,
            episodes: 2,
            questions: 3,
            alpha: 0.5,
            gamma: 0.5,
            epsilon: 0.1,
            epsilon_decay: 0.99,
            seed: 42,
        },
        sar_adapt_version: sar_adapt::VERSION.into(),
        commit: None,
    };
    QTable::from_values(prov, (0..270).map(|i| (i as f32 * 0.1).cos()).collect()).unwrap()
}

pub(crate) fn fix_crc(b: &mut [u8]) {
    if b.len() >= 14 {
        let n = b.len() - 14;
        b[6..10].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = crc32fast::hash(&b[..10 + n]);
        b[10 + n..].copy_from_slice(&crc.to_le_bytes());
    }
}

#[test]
pub(crate) fn qtable_loader_refuses_random_and_corrupted_files() {
    let mut rng = Rng::seeded(0x5154_424c);
    let mut files = shipped_qtables();
    files.push(("sample".into(), sample_qtable().to_bytes()));
    let originals: Vec<QTable> = files
        .iter()
        .map(|(p, b)| QTable::from_bytes(b).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .collect();
    // Random bytes, some behind a valid header.
    for i in 0..20_000u32 {
        let mut b = bytes(&mut rng, 300);
        if i % 2 == 0 {
            let mut h = b"SARQ\x01\x00".to_vec();
            h.extend_from_slice(&(b.len() as u32).to_le_bytes());
            h.append(&mut b);
            h.extend_from_slice(&rng.next_u64().to_le_bytes()[..4]);
            b = h;
        }
        match QTable::from_bytes(&b) {
            Ok(_) => panic!("random bytes accepted as a Q-table: {b:02x?}"),
            Err(e) => assert_one_line("qtable", &e.to_string()),
        }
        if i % 4 == 0 {
            fix_crc(&mut b);
            if let Ok(t) = QTable::from_bytes(&b) {
                panic!("random payload accepted as a Q-table: {t:?}");
            }
        }
    }
    // Mutations of real files: refused unless the bytes are a valid file's.
    let (mut refused, mut reaccepted, mut fixed_ok) = (0u32, 0u32, 0u32);
    for _ in 0..6_000 {
        let k = rng.below(files.len() as u32) as usize;
        let (path, b) = &files[k];
        let m = if rng.chance(0.1) {
            b[..rng.below(b.len() as u32) as usize].to_vec()
        } else {
            mutate(&mut rng, b)
        };
        match QTable::from_bytes(&m) {
            Ok(t) => {
                assert_eq!(&m, b, "{}: a corrupted copy was accepted", path.display());
                assert_eq!(t, originals[k]);
                reaccepted += 1;
            }
            Err(e) => {
                assert_one_line("qtable", &e.to_string());
                refused += 1;
            }
        }
        // With the length and CRC fixed up, the payload decoder and the
        // checks decide: what passes must be a table that writes and loads.
        let mut f = m.clone();
        fix_crc(&mut f);
        if let Ok(t) = QTable::from_bytes(&f) {
            fixed_ok += 1;
            assert!(t.values().iter().all(|v| v.is_finite()));
            let again =
                QTable::from_bytes(&t.to_bytes()).expect("a loaded table writes a valid file");
            assert_eq!(again, t);
        }
    }
    assert!(
        refused > 5_000,
        "refused {refused}, re-accepted {reaccepted}"
    );
    assert!(fixed_ok > 0, "no CRC-fixed mutation reached a valid table");
}
