//! Policy tests: KV-cached decoding against the full forward pass, both paradigms, weight
//! bytes, parameter counts, gradients and config parsing.

use super::*;
use crate::actions::{FORWARD_25, FORWARD_75, LEFT_30, RIGHT_15};
use burn::optim::GradientsParams;
use rand::SeedableRng;
use rand::rngs::StdRng;

fn small_config() -> PolicyConfig {
    PolicyConfig {
        vocab_size: 50,
        max_instruction_len: 12,
        max_seq_len: 160,
        ..PolicyConfig::default()
    }
}

fn random_frames(n: usize, bytes: usize, rng: &mut StdRng) -> Vec<Vec<u8>> {
    (0..n)
        .map(|_| (0..bytes).map(|_| rng.random()).collect())
        .collect()
}

fn refs(frames: &[Vec<u8>]) -> Vec<&[u8]> {
    frames.iter().map(Vec::as_slice).collect()
}

fn max_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    assert_eq!(a.len(), b.len());
    let mut worst = 0f32;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.len(), y.len(), "token counts differ");
        for (p, q) in x.iter().zip(y) {
            worst = worst.max((p - q).abs());
        }
    }
    worst
}

/// Decodes one multi-turn episode with sampling; returns instruction, frames, turns.
fn sampled_episode(
    policy: &Policy,
    instruction: &[u32],
    frames: &[Vec<u8>],
    temperature: f32,
    rng: &mut StdRng,
) -> (Vec<Vec<u32>>, Vec<f32>) {
    let mut state = policy.begin(instruction).unwrap();
    let (mut turns, mut logps) = (Vec::new(), Vec::new());
    for f in frames {
        state.observe(f).unwrap();
        let turn = state
            .sample_turn(Sampling::Temperature(temperature), rng, 3)
            .unwrap();
        logps.extend_from_slice(&turn.log_probs);
        let stop = turn.is_stop();
        turns.push(turn.tokens);
        if stop {
            break;
        }
    }
    (turns, logps)
}

#[test]
fn kv_cache_decoding_matches_full_forward() {
    let config = small_config();
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let mut rng = StdRng::seed_from_u64(7);
    let bytes = config.frame_bytes();
    // Instructions: padded short one, exact length, truncated long one.
    let instructions: Vec<Vec<u32>> = vec![
        vec![3, 9, 4],
        (1..=12).collect(),
        (0..20).map(|i| 1 + (i * 7) % 49).collect(),
    ];
    for temperature in [1.0f32, 1.3] {
        let mut all_frames: Vec<Vec<u8>> = Vec::new();
        let mut seqs = Vec::new();
        let mut decoded = Vec::new();
        for (e, instr) in instructions.iter().enumerate() {
            let frames = random_frames(6, bytes, &mut rng);
            let (turns, logps) = sampled_episode(&policy, instr, &frames, temperature, &mut rng);
            let base = all_frames.len();
            let ids: Vec<usize> = (base..base + turns.len()).collect();
            all_frames.extend(frames.into_iter().take(turns.len()));
            seqs.push(Sequence::multi_turn(instr, &ids, &turns));
            decoded.push(logps);
            eprintln!("episode {e}: {} turns", turns.len());
            assert!(!turns.is_empty(), "episode {e} decoded no turn");
        }
        let out = policy.forward_sequence(&seqs, &refs(&all_frames)).unwrap();
        let full = out.per_sequence_log_probs(temperature);
        let diff = max_diff(&decoded, &full);
        let tokens: usize = decoded.iter().map(Vec::len).sum();
        eprintln!("temperature {temperature}: {tokens} tokens, max |Δ logp| = {diff:e}");
        assert!(
            diff < 1e-4,
            "temperature {temperature}: max |Δ logp| = {diff}"
        );
    }
}

#[test]
fn teacher_forced_decoding_matches_full_forward_over_many_turns() {
    let config = small_config();
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let mut rng = StdRng::seed_from_u64(11);
    let frames = random_frames(7, config.frame_bytes(), &mut rng);
    let turns: Vec<Vec<u32>> = vec![
        vec![FORWARD_75, FORWARD_25, LEFT_30, END_OF_TURN],
        vec![RIGHT_15, END_OF_TURN],
        vec![END_OF_TURN],
        vec![FORWARD_75, FORWARD_75, FORWARD_75, END_OF_TURN],
        vec![LEFT_30, END_OF_TURN],
        vec![FORWARD_25, FORWARD_25, END_OF_TURN],
        vec![RIGHT_15, STOP],
    ];
    let instruction = [5u32, 6, 7, 8, 0, 0, 9];
    let mut state = policy.begin(&instruction).unwrap();
    let mut decoded = Vec::new();
    for (f, turn) in frames.iter().zip(&turns) {
        state.observe(f).unwrap();
        for &t in turn {
            decoded.push(state.push_action(t).unwrap());
        }
    }
    assert!(state.has_ended());
    assert!(matches!(
        state.observe(&frames[0]),
        Err(Error::EpisodeEnded)
    ));
    let seq = Sequence::multi_turn(&instruction, &(0..7).collect::<Vec<_>>(), &turns);
    let out = policy.forward_sequence(&[seq], &refs(&frames)).unwrap();
    let full = out.per_sequence_log_probs(1.0);
    let diff = max_diff(&[decoded], &full);
    assert!(diff < 1e-4, "max |Δ logp| = {diff}");
    // The mask marks exactly one position per action token.
    let n_tokens: usize = turns.iter().map(Vec::len).sum();
    assert_eq!(full[0].len(), n_tokens);
    let mask_sum: f32 = to_vec(out.mask.clone()).iter().sum();
    assert_eq!(mask_sum as usize, n_tokens);
}

#[test]
fn greedy_turns_respect_max_chunk() {
    let config = small_config();
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let mut rng = StdRng::seed_from_u64(3);
    let frames = random_frames(4, config.frame_bytes(), &mut rng);
    let mut state = policy.begin(&[1, 2, 3]).unwrap();
    assert!(matches!(state.greedy_turn(3), Err(Error::NoObservation)));
    for f in &frames {
        state.observe(f).unwrap();
        let turn = state.greedy_turn(2).unwrap();
        assert!(turn.tokens.len() <= 3);
        let last = *turn.tokens.last().unwrap();
        assert!(last == END_OF_TURN || last == STOP);
        if turn.tokens.len() == 3 && last == END_OF_TURN {
            assert_eq!(turn.sampled, vec![true, true, false]);
        }
        if turn.is_stop() {
            break;
        }
    }
}

#[test]
fn single_turn_decoding_matches_full_forward() {
    let config = PolicyConfig {
        paradigm: Paradigm::SingleTurn,
        history_frames: 3,
        ..small_config()
    };
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let frames = random_frames(6, config.frame_bytes(), &mut rng);
    let instruction = [4u32, 8, 15, 16, 23, 42];
    let mut episode = policy.start_episode(&instruction).unwrap();
    let (mut turns, mut decoded) = (Vec::new(), Vec::new());
    for f in &frames {
        let turn = episode
            .act(f, Sampling::Temperature(1.0), &mut rng)
            .unwrap();
        decoded.push(turn.log_probs.clone());
        let stop = turn.is_stop();
        turns.push(turn.tokens);
        if stop {
            break;
        }
    }
    let seqs = episode_sequences(&config, &instruction, &turns);
    assert_eq!(seqs.len(), turns.len());
    for (t, s) in seqs.iter().enumerate() {
        let n_frames = s
            .items
            .iter()
            .filter(|i| matches!(i, SeqItem::Frame(_)))
            .count();
        assert_eq!(n_frames, (t + 1).min(3));
    }
    let out = policy.forward_sequence(&seqs, &refs(&frames)).unwrap();
    let diff = max_diff(&decoded, &out.per_sequence_log_probs(1.0));
    assert!(diff < 1e-4, "max |Δ logp| = {diff}");
}

#[test]
fn weights_round_trip_through_bytes() {
    let config = small_config();
    let train_dev = Device::flex().autodiff();
    let policy = Policy::new(&config, &train_dev).unwrap();
    let bytes = policy.to_bytes().unwrap();
    let plain = Device::flex();
    let a = Policy::from_bytes(&config, &bytes, &plain).unwrap();
    let b = Policy::from_bytes(&config, &a.to_bytes().unwrap(), &plain).unwrap();
    let mut rng = StdRng::seed_from_u64(9);
    let frames = random_frames(3, config.frame_bytes(), &mut rng);
    let turns = vec![
        vec![FORWARD_25, END_OF_TURN],
        vec![LEFT_30, END_OF_TURN],
        vec![STOP],
    ];
    let seq = Sequence::multi_turn(&[1, 2, 3], &[0, 1, 2], &turns);
    let lp = |p: &Policy| {
        p.forward_sequence(std::slice::from_ref(&seq), &refs(&frames))
            .unwrap()
            .per_sequence_log_probs(1.0)
    };
    let original = lp(&policy.valid());
    assert_eq!(lp(&a), original);
    assert_eq!(lp(&b), original);
    // A different architecture is rejected.
    let other = PolicyConfig {
        d_model: 64,
        ..config
    };
    assert!(Policy::from_bytes(&other, &bytes, &plain).is_err());
}

#[test]
fn parameter_counts_add_up() {
    let config = PolicyConfig::default();
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let counts = policy.parameter_counts();
    let sum: usize = counts.iter().map(|(_, n)| n).sum();
    assert_eq!(sum, policy.num_params());
    assert_eq!(counts.len(), 7 + config.n_layers - 1);
    let d = config.d_model;
    let block = 2 * 2 * d
        + (d * 3 * d + 3 * d)
        + (d * d + d)
        + (d * config.d_ff + config.d_ff)
        + (config.d_ff * d + d);
    assert!(
        counts
            .iter()
            .all(|(n, c)| !n.starts_with("blocks") || *c == block)
    );
    eprintln!(
        "quickstart policy: {} parameters {counts:?}",
        policy.num_params()
    );
}

#[test]
fn gradients_reach_all_parameters_unless_the_encoder_is_frozen() {
    let mut rng = StdRng::seed_from_u64(2);
    // Frozen from the config, and frozen later (RL's `rl.freeze_encoder`) on the same weights.
    for (freeze, later) in [(false, false), (true, false), (true, true)] {
        let config = PolicyConfig {
            freeze_encoder: freeze && !later,
            ..small_config()
        };
        let mut policy = Policy::new(&config, &Device::flex().autodiff()).unwrap();
        if later {
            policy = policy.with_frozen_encoder(true);
        }
        let config = policy.config().clone();
        let frames = random_frames(2, config.frame_bytes(), &mut rng);
        // Every word id appears so every embedding row could get a gradient; it does not
        // matter for the count, which is per parameter tensor.
        let seq = Sequence::multi_turn(
            &[1, 2, 3],
            &[0, 1],
            &[vec![FORWARD_25, END_OF_TURN], vec![STOP]],
        );
        let out = policy.forward_sequence(&[seq], &refs(&frames)).unwrap();
        let loss = out.target_log_probs(1.0).sum().neg();
        let grads = GradientsParams::from_grads(loss.backward(), &policy);
        let n_tensors = policy.encoder.convs.len() * 2 + 2;
        let total = 3 + 2 + 2 + config.n_layers * 12 + n_tensors;
        let expected = if freeze { total - n_tensors } else { total };
        assert_eq!(grads.len(), expected, "freeze_encoder = {freeze}");
    }
}

#[test]
fn a_frozen_encoder_builds_no_autodiff_graph() {
    // Its tokens enter the graph as constants, with the trained encoder's values
    // (`tests/frozen_memory.rs` checks no graph is left behind).
    let mut rng = StdRng::seed_from_u64(4);
    let policy = Policy::new(&small_config(), &Device::flex().autodiff()).unwrap();
    let frames = random_frames(2, small_config().frame_bytes(), &mut rng);
    let trained = policy.encode_frames(&refs(&frames)).unwrap();
    assert!(trained.is_autodiff() && trained.is_tracked());
    let frozen = policy.with_frozen_encoder(true);
    let tokens = frozen.encode_frames(&refs(&frames)).unwrap();
    assert!(tokens.is_autodiff(), "still usable in the training graph");
    assert!(
        !tokens.is_tracked(),
        "no graph recorded for the frozen encoder"
    );
    // The same values either way, and plain-device inference is untouched.
    let diff = (tokens - trained.detach()).abs().max().into_scalar::<f32>();
    assert_eq!(diff, 0.0);
    let plain = frozen.valid().encode_frames(&refs(&frames)).unwrap();
    assert!(!plain.is_autodiff());
}

#[test]
fn config_parses_with_defaults_and_rejects_unknown_fields() {
    let c: PolicyConfig = toml::from_str("paradigm = \"single_turn\"\nd_model = 64").unwrap();
    assert_eq!(c.paradigm, Paradigm::SingleTurn);
    assert_eq!(c.d_model, 64);
    assert_eq!(c.n_layers, PolicyConfig::default().n_layers);
    assert!(toml::from_str::<PolicyConfig>("d_modle = 64").is_err());
    let json = serde_json::to_string(&PolicyConfig::default()).unwrap();
    assert_eq!(
        serde_json::from_str::<PolicyConfig>(&json).unwrap(),
        PolicyConfig::default()
    );
    let bad = PolicyConfig {
        n_heads: 3,
        image_size: 60,
        ..PolicyConfig::default()
    };
    let Err(Error::InvalidConfig(msg)) = bad.validate() else {
        panic!("expected invalid config");
    };
    assert!(
        msg.contains("n_heads") && msg.contains("image_size"),
        "{msg}"
    );
}

#[test]
fn bad_inputs_are_errors() {
    let config = small_config();
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let frame = vec![0u8; config.frame_bytes()];
    assert!(matches!(
        policy.forward_sequence(&[], &[]),
        Err(Error::EmptyBatch)
    ));
    let seq = Sequence::multi_turn(&[1], &[1], &[vec![STOP]]);
    assert!(matches!(
        policy.forward_sequence(&[seq], &[&frame]),
        Err(Error::FrameIndex { .. })
    ));
    let seq = Sequence::multi_turn(&[1], &[0], &[vec![11]]);
    assert!(matches!(
        policy.forward_sequence(&[seq], &[&frame]),
        Err(Error::InvalidActionToken(11))
    ));
    assert!(matches!(
        policy.begin(&[50]),
        Err(Error::InvalidInstructionToken { .. })
    ));
    let mut state = policy.begin(&[1]).unwrap();
    assert!(matches!(
        state.observe(&frame[1..]),
        Err(Error::FrameSize { .. })
    ));
    // max_seq_len 160 = 12 + 37 turns of 4 frame tokens (+ EOT) ... eventually too long.
    let mut err = None;
    for _ in 0..40 {
        if let Err(e) = state.observe(&frame) {
            err = Some(e);
            break;
        }
        if let Err(e) = state.push_action(END_OF_TURN) {
            err = Some(e);
            break;
        }
    }
    assert!(matches!(err, Some(Error::SequenceTooLong { .. })));
}

/// A DAgger episode's one sequence scores each label exactly as decoding does after the
/// executed history: the incremental decoder fed the executed tokens, then asked for the
/// label's log-probs, matches the teacher-forced forward pass, whose only targets are the
/// labels (turn 1's executed chunk is its label, so it is a plain target).
#[test]
fn labelled_turns_score_the_label_after_the_executed_history() {
    let config = small_config();
    let policy = Policy::new(&config, &Device::flex()).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let frames = random_frames(4, config.frame_bytes(), &mut rng);
    let (executed, labels) = dagger_episode();
    let instruction = [5u32, 6, 7];
    let seqs = labelled_sequences(&config, &instruction, &executed, &labels);
    assert_eq!(seqs.len(), 1, "one sequence per episode");
    let out = policy.forward_sequence(&seqs, &refs(&frames)).unwrap();
    let full = &out.per_sequence_log_probs(1.0)[0];
    assert_eq!(
        full.len(),
        labels.iter().map(Vec::len).sum::<usize>(),
        "only labels are targets"
    );
    let mut offset = 0;
    for (t, label) in labels.iter().enumerate() {
        let mut state = policy.begin(&instruction).unwrap();
        for (f, exec) in frames.iter().zip(&executed).take(t) {
            state.observe(f).unwrap();
            for &tok in exec {
                state.push_action(tok).unwrap();
            }
        }
        state.observe(&frames[t]).unwrap();
        let decoded: Vec<f32> = label
            .iter()
            .map(|&tok| state.push_action(tok).unwrap())
            .collect();
        let scored = full[offset..offset + label.len()].to_vec();
        offset += label.len();
        let diff = max_diff(&[decoded], &[scored]);
        assert!(diff < 1e-4, "turn {t}: max |Δ logp| = {diff}");
    }
}

/// Four DAgger turns, executed and labelled: turn 1 agreed with the expert, the last stopped.
fn dagger_episode() -> (Vec<Vec<u32>>, Vec<Vec<u32>>) {
    let executed = vec![
        vec![FORWARD_75, END_OF_TURN],
        vec![LEFT_30, END_OF_TURN],
        vec![LEFT_30, LEFT_30, END_OF_TURN],
        vec![STOP],
    ];
    let labels = vec![
        vec![RIGHT_15, FORWARD_25, END_OF_TURN],
        vec![LEFT_30, END_OF_TURN],
        vec![FORWARD_75, END_OF_TURN],
        vec![FORWARD_25, END_OF_TURN],
    ];
    (executed, labels)
}

/// The one labelled sequence of an episode is the sum of its per-turn sequences (each turn's
/// label after the executed history, as DAgger trained before label runs): the same loss and
/// the same gradients, to float rounding.
#[test]
fn a_label_run_trains_as_the_per_turn_sequences_it_replaces() {
    let config = small_config();
    let policy = Policy::new(&config, &Device::flex().autodiff()).unwrap();
    let mut rng = StdRng::seed_from_u64(8);
    let frames = random_frames(4, config.frame_bytes(), &mut rng);
    let (executed, labels) = dagger_episode();
    let instruction = [9u32, 3, 7, 1];
    let mut per_turn = Vec::new();
    let mut context = Vec::new();
    for (t, (exec, label)) in executed.iter().zip(&labels).enumerate() {
        let mut items = context.clone();
        items.push(SeqItem::Frame(t));
        items.extend(label.iter().map(|&tok| SeqItem::Action(tok)));
        per_turn.push(Sequence {
            instruction: instruction.to_vec(),
            items,
        });
        context.push(SeqItem::Frame(t));
        context.extend(exec.iter().map(|&tok| SeqItem::Given(tok)));
    }
    let one = labelled_sequences(&config, &instruction, &executed, &labels);
    let grads_of = |seqs: &[Sequence]| {
        let out = policy.forward_sequence(seqs, &refs(&frames)).unwrap();
        let loss = out.target_log_probs(1.0).sum().neg();
        let value = loss.clone().into_scalar::<f32>();
        let g = loss.backward();
        let read = |t: Tensor<2>| to_vec(t);
        let pos = policy.pos_embed.weight.val().grad(&g).map(read).unwrap();
        let qkv = policy.blocks[0]
            .qkv
            .weight
            .val()
            .grad(&g)
            .map(read)
            .unwrap();
        let head = policy.head.weight.val().grad(&g).map(read).unwrap();
        (value, [pos, qkv, head])
    };
    let (a, ga) = grads_of(&per_turn);
    let (b, gb) = grads_of(&one);
    assert!((a - b).abs() < 1e-4 * a.abs().max(1.0), "loss {a} vs {b}");
    for (name, (x, y)) in ["pos_embed", "qkv", "head"].iter().zip(ga.iter().zip(&gb)) {
        let worst = (x.iter().zip(y))
            .map(|(p, q)| (p - q).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-5, "{name}: max |Δ grad| = {worst}");
    }
    // An action target right after a label run would be predicted from the label branch.
    let bad = Sequence {
        instruction: instruction.to_vec(),
        items: vec![
            SeqItem::Frame(0),
            SeqItem::Label(FORWARD_25),
            SeqItem::Action(STOP),
        ],
    };
    let err = policy.forward_sequence(&[bad], &refs(&frames)).unwrap_err();
    assert!(matches!(err, Error::TargetAfterLabels), "{err}");
}

/// `policy` with its STOP logit pushed down by 1e4, so that sampled episodes never end.
fn never_stopping(mut policy: Policy) -> Policy {
    let bias = policy
        .head
        .bias
        .take()
        .expect("the action head has a bias")
        .val();
    let mut offsets = vec![0f32; ACTION_VOCAB_SIZE];
    offsets[STOP as usize] = -1e4;
    let offsets = Tensor::<1>::from_data(
        TensorData::new(offsets, [ACTION_VOCAB_SIZE]),
        &bias.device(),
    );
    policy.head.bias = Some(burn::module::Param::from_tensor(bias + offsets));
    policy
}

#[test]
fn a_sliding_context_decodes_past_a_full_one_from_its_recent_turns() {
    let config = small_config();
    let policy = never_stopping(Policy::new(&config, &Device::flex()).unwrap());
    let mut rng = StdRng::seed_from_u64(11);
    let frames = random_frames(70, config.frame_bytes(), &mut rng);
    let instruction = [4u32, 8, 15, 16, 23, 42];
    let mut plain = policy.start_episode(&instruction).unwrap();
    let mut sliding = policy.start_evaluation(&instruction).unwrap();
    let (mut rng_a, mut rng_b) = (StdRng::seed_from_u64(3), StdRng::seed_from_u64(3));
    let mut turns: Vec<Turn> = Vec::new();
    // The same decoder as the plain one while the plain one has room.
    while plain.has_room() {
        let a = plain.act(&frames[turns.len()], Sampling::Temperature(1.0), &mut rng_a);
        let b = sliding.act(&frames[turns.len()], Sampling::Temperature(1.0), &mut rng_b);
        let (a, b) = (a.unwrap(), b.unwrap());
        assert_eq!(a, b, "turn {} before the context filled", turns.len());
        turns.push(b);
    }
    let filled_at = turns.len();
    assert!(filled_at < 40, "the context filled after {filled_at} turns");
    // The slides so far after each turn.
    let mut slides_after = vec![0; turns.len()];
    while turns.len() < frames.len() {
        assert!(sliding.has_room());
        let turn = sliding.act(&frames[turns.len()], Sampling::Temperature(1.0), &mut rng_b);
        turns.push(turn.unwrap());
        slides_after.push(sliding.slides().map_or(0, |s| s.1));
    }
    let EpisodeDecoder::Sliding(s) = &sliding else {
        panic!("a multi-turn evaluation slides");
    };
    assert!(
        s.slides() >= 2,
        "{} slides over {} turns",
        s.slides(),
        turns.len()
    );
    assert!(s.len() <= config.max_seq_len);
    // The turns since the last slide were decoded from the instruction and the turns kept in
    // the cache, at positions from the instruction on: the full forward over that sequence
    // agrees on them (the kept turns before them were decoded in the longer context).
    let kept = s.cached_turns();
    let first = turns.len() - kept;
    let tokens: Vec<Vec<u32>> = turns[first..].iter().map(|t| t.tokens.clone()).collect();
    let ids: Vec<usize> = (0..kept).collect();
    let seq = Sequence::multi_turn(&instruction, &ids, &tokens);
    let out = policy
        .forward_sequence(&[seq], &refs(&frames[first..]))
        .unwrap();
    let full = &out.per_sequence_log_probs(1.0)[0];
    let since = slides_after.iter().position(|&n| n == s.slides()).unwrap();
    assert!(
        since > first && since < turns.len(),
        "turns after the last slide"
    );
    let decoded: Vec<f32> = turns[since..]
        .iter()
        .flat_map(|t| t.log_probs.clone())
        .collect();
    let tail = full[full.len() - decoded.len()..].to_vec();
    let diff = max_diff(&[decoded], &[tail]);
    assert!(diff < 1e-4, "max |Δ logp| = {diff}");
}

/// A turn replaced by what was executed instead leaves the decoder as if it had decoded the
/// executed tokens itself: the next turn's log-probs are those after the executed history.
#[test]
fn a_replaced_turn_leaves_the_executed_history() {
    let config = small_config();
    let policy = never_stopping(Policy::new(&config, &Device::flex()).unwrap());
    let mut rng = StdRng::seed_from_u64(21);
    let frames = random_frames(3, config.frame_bytes(), &mut rng);
    let instruction = [2u32, 4, 6];
    let executed = [vec![FORWARD_75, FORWARD_75, END_OF_TURN], vec![STOP]];
    for sliding in [false, true] {
        let mut decoder = if sliding {
            policy.start_evaluation(&instruction).unwrap()
        } else {
            policy.start_episode(&instruction).unwrap()
        };
        let mut sample = StdRng::seed_from_u64(1);
        for (f, exec) in frames.iter().zip(&executed) {
            let own = decoder
                .act(f, Sampling::Temperature(1.0), &mut sample)
                .unwrap();
            assert_ne!(&own.tokens, exec, "the policy never stops");
            decoder.replace_turn(exec).unwrap();
        }
        // After an executed STOP nothing more is decoded; before it, the history is executed.
        assert!(
            decoder
                .act(&frames[2], Sampling::Greedy, &mut sample)
                .is_err()
        );
        let mut replay = policy.start_episode(&instruction).unwrap();
        replay
            .act(&frames[0], Sampling::Greedy, &mut sample)
            .unwrap();
        replay.replace_turn(&executed[0]).unwrap();
        let EpisodeDecoder::MultiTurn(state) = &mut replay else {
            panic!("multi-turn")
        };
        let mut fresh = policy.begin(&instruction).unwrap();
        fresh.observe(&frames[0]).unwrap();
        for &tok in &executed[0] {
            fresh.push_action(tok).unwrap();
        }
        assert_eq!(state.len(), fresh.len());
        state.observe(&frames[1]).unwrap();
        fresh.observe(&frames[1]).unwrap();
        let (a, b) = (state.greedy_turn(3).unwrap(), fresh.greedy_turn(3).unwrap());
        assert_eq!(a.tokens, b.tokens, "sliding {sliding}");
        let diff = max_diff(&[a.log_probs], &[b.log_probs]);
        assert!(diff < 1e-5, "max |Δ logp| = {diff}");
    }
}
