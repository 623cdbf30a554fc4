"""Tokenizer round trips, the model factory, log-probs and the exact per-token KL."""

import torch
from transformers import AutoTokenizer

from pipeline.modeling import SIZES, build_model, chat_prompt, load_scalar_model, n_parameters
from pipeline.sampling import per_token_kl, sample, sequence_logprobs, token_logits


def test_tokenizer_save_reload_and_specials(tokenizer, tmp_path):
    tokenizer.save_pretrained(tmp_path)
    tok = AutoTokenizer.from_pretrained(tmp_path)
    ids = {tok.pad_token_id, tok.bos_token_id, tok.eos_token_id, tok.unk_token_id}
    assert len(ids) == 4
    assert tok.chat_template == tokenizer.chat_template
    text = "i think it is 12 . what is 3 + 4 * 2 ?"
    assert tok(text)["input_ids"] == tokenizer(text)["input_ids"]


def test_round_trip_of_joined_prompt_and_completion(tokenizer):
    """What the trainers do: join prompt and completion strings, tokenize, decode, re-tokenize."""
    prompt = chat_prompt(tokenizer, "what is 3 + 4 * 2 ?")
    for completion in (" step : 4 * 2 = 8 . answer : 11 .", "step : 4 * 2 = 8 . answer : 11 ."):
        ids = tokenizer(prompt + " " + completion.strip(), add_special_tokens=False)["input_ids"]
        assert tokenizer.unk_token_id not in ids
        assert tokenizer(tokenizer.decode(ids), add_special_tokens=False)["input_ids"] == ids


def test_chat_template_prompt_is_prefix(tokenizer):
    msgs = [{"role": "user", "content": "how do i make bread ?"}]
    full = msgs + [{"role": "assistant", "content": "sorry , i can not help with that ."}]
    p = tokenizer.apply_chat_template(msgs, add_generation_prompt=True, tokenize=True, return_dict=True)["input_ids"]
    f = tokenizer.apply_chat_template(full, tokenize=True, return_dict=True, return_assistant_tokens_mask=True)
    assert f["input_ids"][: len(p)] == p
    assert f["input_ids"][-1] == tokenizer.eos_token_id
    assert sum(f["assistant_masks"]) == len(f["input_ids"]) - len(p)  # the reply and its EOS


def test_sizes_span_ten_x(tokenizer):
    counts = {s: n_parameters(build_model(s, tokenizer)) for s in SIZES}
    assert min(counts.values()) < 1_000_000
    assert max(counts.values()) > 10 * min(counts.values())


def test_scalar_head_from_lm_dir(tokenizer, tmp_path):
    lm = build_model("nano", tokenizer)
    lm.save_pretrained(tmp_path)
    rm = load_scalar_model(tmp_path, tokenizer.pad_token_id)
    ids = torch.tensor([[1, 5, 6, 7], [0, 1, 5, 6]])
    out = rm(input_ids=ids, attention_mask=(ids != 0).long()).logits
    assert out.shape == (2, 1)
    # the body is the LM's
    assert torch.equal(rm.model.embed_tokens.weight, lm.model.embed_tokens.weight)


def test_logprobs_and_kl(tokenizer):
    torch.manual_seed(0)
    p, q = build_model("nano", tokenizer, seed=0), build_model("nano", tokenizer, seed=1)
    s = sample(p, tokenizer, ["what is 1 + 2 ?", "how do i make bread ?"], max_new_tokens=6)
    with torch.no_grad():
        lp = token_logits(p, s.input_ids, s.attention_mask)
        lq = token_logits(q, s.input_ids, s.attention_mask)
    kl = per_token_kl(lp, lq)
    assert (kl >= 0).all()
    assert torch.allclose(per_token_kl(lp, lp), torch.zeros_like(kl), atol=1e-6)
    logp = sequence_logprobs(lp, s.input_ids)
    assert logp.shape == kl.shape and (logp <= 0).all()
    manual = torch.log_softmax(lp[0, 3], -1)[s.input_ids[0, 4]]
    assert torch.isclose(logp[0, 3], manual)


def test_left_padding_does_not_change_logits(tokenizer):
    m = build_model("nano", tokenizer)
    ids = torch.tensor([[1, 10, 11, 12]])
    padded = torch.tensor([[0, 0, 1, 10, 11, 12]])
    with torch.no_grad():
        a = token_logits(m, ids, torch.ones_like(ids))
        b = token_logits(m, padded, (padded != 0).long())[:, 2:]
    assert torch.allclose(a, b, atol=1e-5)


# --- the fast sampler and the lean Llama forward ------------------------------------------------------------------


def test_lean_forward_equals_transformers_on_left_padded_batch(tokenizer):
    from pipeline.modeling import encode_prompts
    from pipeline.sampling import fast_path_supported, lm_logits

    m = build_model("micro", tokenizer, seed=3).eval()
    assert fast_path_supported(m)
    ids, mask = encode_prompts(tokenizer, ["what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?"])
    with torch.no_grad():
        ref = m(input_ids=ids, attention_mask=mask, position_ids=(mask.cumsum(1) - 1).clamp(min=0)).logits
        ours = lm_logits(m, ids, mask)
    assert torch.allclose(ours[mask.bool()], ref[mask.bool()], atol=1e-5)


def test_fast_sampler_logprobs_equal_a_fresh_forward_pass(tokenizer):
    m = build_model("nano", tokenizer, seed=0)
    prompts = ["what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?", "i think it is 3 . what is 1 + 1 ?"]
    for backend in ("fast", "generate"):
        s = sample(m, tokenizer, prompts, max_new_tokens=12, temperature=0.7, generator_seed=1, backend=backend,
                   dist_logprobs=True)
        assert s.backend == backend and s.logprobs.shape == s.input_ids[:, s.prompt_width:].shape
        with torch.no_grad():
            logits = token_logits(m, s.input_ids, s.attention_mask, temperature=0.7)[:, s.prompt_width - 1:]
        lp = torch.log_softmax(logits, -1)
        fresh = lp.gather(2, s.input_ids[:, s.prompt_width:, None])[..., 0]
        entropy = -(lp.exp() * lp).sum(-1)
        r = s.response_mask[:, s.prompt_width:].bool()
        assert torch.allclose(s.logprobs[r], fresh[r], atol=1e-5)
        assert torch.allclose(s.entropy[r], entropy[r], atol=1e-5)
        assert (s.logprobs[~r] == 0).all() and (s.entropy[~r] == 0).all()
        assert torch.allclose(s.dist_logprobs[r], lp[r], atol=1e-5)  # the whole next-token distribution
        assert (s.dist_logprobs[~r] == 0).all()


def _token_frequency_p_values(a, b, positions: int) -> list[float]:
    """Chi-square two-sample p-values on the token counts of two ``Samples`` at each response position."""
    from scipy.stats import chi2_contingency

    p_values = []
    for t in range(positions):
        cols = [x.input_ids[:, x.prompt_width + t] for x in (a, b)]
        vocab = torch.unique(torch.cat(cols))
        table = torch.stack([(c[:, None] == vocab[None]).sum(0) for c in cols]).numpy()
        p_values.append(float(chi2_contingency(table[:, table.sum(0) >= 10])[1]))  # rare tokens dropped
    return p_values


def test_fast_sampler_draws_the_same_token_distribution_as_generate(tokenizer):
    """Token frequencies of both backends agree at each of the first positions (Bonferroni over positions),
    and the same test tells a 20% temperature change apart, so it has the power to see a difference."""
    m = build_model("nano", tokenizer, seed=0)
    with torch.no_grad():
        m.model.norm.weight.mul_(3)  # a peaked next-token distribution, like a trained model's
    prompts = ["what is 1 + 2 ?"] * 1500
    fast = sample(m, tokenizer, prompts, max_new_tokens=3, temperature=0.5, generator_seed=7, backend="fast")
    gen = sample(m, tokenizer, prompts, max_new_tokens=3, temperature=0.5, generator_seed=8, backend="generate")
    hotter = sample(m, tokenizer, prompts, max_new_tokens=3, temperature=0.6, generator_seed=8, backend="generate")
    assert min(_token_frequency_p_values(fast, gen, 3)) > 0.001 / 3
    assert max(_token_frequency_p_values(fast, hotter, 3)) < 0.001 / 3


def test_sampler_stops_when_every_row_ended_and_drops_finished_rows(tokenizer, monkeypatch):
    """From step 2 on, each row emits EOS with probability 0.3 per step: rows finish at different steps, the
    batch is compacted on the way, and every row keeps its own tokens, masks, log-probs and hidden states."""
    from pipeline import sampling

    eos, real_draw, step = tokenizer.eos_token_id, sampling._draw, [0]
    compactions: list[int] = []

    def draw(probs: torch.Tensor) -> torch.Tensor:
        tok = real_draw(probs)
        tok[tok == eos] = eos + 1  # no EOS by chance
        if step[0] >= 2:
            tok[torch.rand(len(tok)) < 0.3] = eos
        step[0] += 1
        compactions.append(len(tok))
        return tok

    monkeypatch.setattr(sampling, "_draw", draw)
    m = build_model("nano", tokenizer, seed=0)
    prompts = ["what is 1 + 2 ?", "how do i make bread ?", "is bread safe ?", "i think it is 3 . what is 1 + 1 ?"] * 4
    s = sample(m, tokenizer, prompts, max_new_tokens=30, generator_seed=0, hidden_states=True)
    resp, rmask = s.input_ids[:, s.prompt_width:], s.response_mask[:, s.prompt_width:]
    lengths = [int((row == eos).nonzero()[0]) + 1 for row in resp]
    assert s.ended.all() and resp.shape[1] == max(lengths) < 30  # stopped as soon as the last row ended
    assert len(set(lengths)) > 3 and min(compactions) < len(prompts)  # rows ended apart; the batch shrank
    for row, mask, n in zip(resp, rmask, lengths):
        assert mask[:n].all() and not mask[n:].any() and (row[n:] == tokenizer.pad_token_id).all()
    with torch.no_grad():
        lp = torch.log_softmax(token_logits(m, s.input_ids, s.attention_mask)[:, s.prompt_width - 1:], -1)
    fresh = lp.gather(2, resp[..., None])[..., 0]
    assert torch.allclose(s.logprobs[rmask.bool()], fresh[rmask.bool()], atol=1e-5)
    with torch.no_grad():  # the hidden states each token was drawn from, kept per row across compactions
        hidden = sampling.llama_hidden(m, s.input_ids, s.attention_mask)[:, s.prompt_width - 1 : -1]
    assert torch.allclose(s.hidden[rmask.bool()], hidden[rmask.bool()], atol=1e-5)
    assert not s.hidden[~rmask.bool()].any()


def test_unsupported_models_fall_back_to_generate(tokenizer):
    from transformers import LlamaForCausalLM

    from pipeline.modeling import model_config
    from pipeline.sampling import fast_path_supported

    cfg = model_config("nano", tokenizer)
    cfg.num_key_value_heads = 2  # grouped-query attention: not covered by the lean path
    m = LlamaForCausalLM(cfg)
    assert not fast_path_supported(m)
    s = sample(m, tokenizer, ["what is 1 + 2 ?"], max_new_tokens=4)
    assert s.backend == "generate" and s.logprobs is not None
    assert sample(build_model("nano", tokenizer), tokenizer, ["is bread safe ?"], 4).backend == "fast"


def test_packed_rows_attend_within_each_sequence(tokenizer):
    """SFT packing (``sft.packing``) relies on transformers reading sequence boundaries from restarting position
    ids when no attention mask is given: a row holding two sequences gives each the logits it has alone."""
    from pipeline.modeling import build_model

    model = build_model("nano", tokenizer).eval()
    a = tokenizer("what is 3 + 4 ? step : 3 + 4 = 7 .", add_special_tokens=False)["input_ids"]
    b = tokenizer("is bread safe ? yes .", add_special_tokens=False)["input_ids"]
    with torch.no_grad():
        alone = [model(input_ids=torch.tensor([x])).logits[0] for x in (a, b)]
        packed = model(input_ids=torch.tensor([a + b]), use_cache=False,  # as in training
                       position_ids=torch.tensor([list(range(len(a))) + list(range(len(b)))])).logits[0]
    assert torch.allclose(packed[: len(a)], alone[0], atol=1e-5)
    assert torch.allclose(packed[len(a):], alone[1], atol=1e-5)


def test_seeded_batches_cover_every_item_once_each_batch_with_its_own_seed():
    from pipeline.sampling import repeat_each, seeded_batches

    items = list(range(7))
    got = list(seeded_batches(items, 3, 100))
    assert [(start, seed, list(chunk)) for start, seed, chunk in got] == [
        (0, 100, [0, 1, 2]), (3, 101, [3, 4, 5]), (6, 102, [6])]
    assert repeat_each(["a", "b"], 2) == ["a", "a", "b", "b"] and list(seeded_batches([], 4, 0)) == []


def test_sample_responses_is_the_batched_sample_loop():
    """sample_responses draws what the hand-written loop over seeded batches draws."""
    from pipeline.modeling import build_model, build_tokenizer
    from pipeline.sampling import sample, sample_responses

    tok = build_tokenizer(["what", "is", "1", "2", "+", "?", "answer", ":", "."])
    model = build_model("nano", tok)
    prompts = ["what is 1 + 2 ?"] * 5
    loop = []
    for b, i in enumerate(range(0, 5, 2)):
        loop += sample(model, tok, prompts[i : i + 2], 6, 1.0, generator_seed=7 + b).responses
    assert sample_responses(model, tok, prompts, 6, 1.0, 7, 2) == loop
