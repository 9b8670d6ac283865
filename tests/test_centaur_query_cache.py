"""Hydra's vocabulary embedding is reused in inference only while vocabulary and weights are unchanged."""

from __future__ import annotations

import torch

from centaur.hydra import HydraConfig, ScoreDecoder


def _decoder():
    torch.manual_seed(0)
    return ScoreDecoder(HydraConfig(d_model=16, num_layers=1, num_heads=2, vocab_poses=4)).eval()


def test_reused_output_equals_a_fresh_forward_and_follows_weight_updates():
    dec = _decoder()
    vocab = torch.randn(32, 4, 3)
    scene, ego = torch.randn(2, 5, 16), torch.randn(2, 8)
    with torch.no_grad():
        first = dec(scene, vocab, ego)
        assert dec.query_embedding(vocab) is dec.query_embedding(vocab)  # reused
        again = dec(scene, vocab, ego)
        torch.testing.assert_close(again, first, rtol=0, atol=0)
        dec.embed[0].weight.add_(0.5)  # an in-place update (an optimiser's, a TTT step's)
        changed = dec(scene, vocab, ego)
    fresh = dec(scene, vocab, ego).detach()  # with gradients: never cached
    torch.testing.assert_close(changed, fresh, rtol=0, atol=0)
    assert not torch.equal(changed, first)


def test_another_vocabulary_or_an_in_place_edit_is_embedded_anew():
    dec = _decoder()
    a, b = torch.randn(32, 4, 3), torch.randn(32, 4, 3)
    with torch.no_grad():
        ea = dec.query_embedding(a)
        eb = dec.query_embedding(b)
        assert not torch.equal(ea, eb)
        b.mul_(2.0)
        torch.testing.assert_close(dec.query_embedding(b), dec.embed(b.flatten(1)), rtol=0, atol=0)
    with torch.inference_mode():
        c = torch.randn(32, 4, 3)
        torch.testing.assert_close(dec.query_embedding(c), dec.embed(c.flatten(1)), rtol=0, atol=0)
