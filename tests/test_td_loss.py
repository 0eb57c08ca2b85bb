"""QMIX's TD target on a hand-made batch: masks, terminal steps and time-out bootstrapping."""

import pytest
import torch

from mcrr_core.learn.td_loss import double_q_next, masked_td_loss, td_targets


def test_td_targets_terminal_truncated_and_padding():
    gamma = 0.5
    # episode 0: 3 steps, ends terminal (a win); episode 1: 2 steps then padding, time-out
    reward = torch.tensor([[1.0, 2.0, 3.0], [0.5, 0.25, 0.0]])
    terminated = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])  # time-out is not terminal
    filled = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    q_next = torch.tensor([[10.0, 20.0, 30.0], [4.0, 8.0, 99.0]])
    y = td_targets(reward, terminated, q_next, gamma)
    expected = torch.tensor(
        [
            [1 + 0.5 * 10, 2 + 0.5 * 20, 3.0],  # terminal: no bootstrap
            [0.5 + 0.5 * 4, 0.25 + 0.5 * 8, 99 * 0.5],
        ]
    )  # last real step bootstraps
    assert torch.allclose(y, expected)
    q_tot = torch.tensor([[6.0, 12.0, 2.0], [2.5, 4.25, -1000.0]])
    # errors: 0, 0, -1 | 0, 0, (padding ignored)
    assert masked_td_loss(q_tot, y, filled).item() == pytest.approx((1.0**2) / 5)


def test_double_q_picks_with_online_and_values_with_target():
    online = torch.tensor([[[[1.0, 5.0, 3.0]]]])  # online argmax: action 1 ...
    target = torch.tensor([[[[7.0, 2.0, 9.0]]]])
    avail = torch.tensor([[[[True, True, True]]]])
    assert double_q_next(online, target, avail).item() == 2.0  # ... valued by the target net
    avail = torch.tensor([[[[True, False, True]]]])  # unavailable actions are never picked
    assert double_q_next(online, target, avail).item() == 9.0


def test_td_lambda_targets_by_hand_and_lambda_zero_is_one_step():
    from mcrr_core.learn.td_loss import td_lambda_targets

    gamma, lam = 0.5, 0.5
    # episode 0: 3 steps ending terminal; episode 1: 2 real steps then padding (a time-out)
    reward = torch.tensor([[1.0, 2.0, 3.0], [0.5, 0.25, 0.0]])
    terminated = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    filled = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    q_next = torch.tensor([[10.0, 20.0, 30.0], [4.0, 8.0, 99.0]])
    y = td_lambda_targets(reward, terminated, q_next, filled, gamma, lam)
    # episode 0, backward: y2 = 3 (terminal); y1 = 2 + 0.5*(0.5*20 + 0.5*3) = 7.75;
    #                      y0 = 1 + 0.5*(0.5*10 + 0.5*7.75) = 5.4375
    # episode 1: y1 = 0.25 + 0.5*8 = 4.25 (last real step: bootstrap only);
    #            y0 = 0.5 + 0.5*(0.5*4 + 0.5*4.25) = 2.5625
    expected = torch.tensor([[5.4375, 7.75, 3.0], [2.5625, 4.25, 0.0 + 0.5 * 99.0]])
    assert torch.allclose(y[:, :2], expected[:, :2]) and y[0, 2] == 3.0
    assert torch.equal(
        td_lambda_targets(reward, terminated, q_next, filled, gamma, 0.0), td_targets(reward, terminated, q_next, gamma)
    )
    # lambda = 1: Monte Carlo return inside the episode, bootstrapped only at its last real step
    y1 = td_lambda_targets(reward, terminated, q_next, filled, gamma, 1.0)
    assert y1[0, 0].item() == pytest.approx(1 + 0.5 * 2 + 0.25 * 3)
    assert y1[1, 0].item() == pytest.approx(0.5 + 0.5 * (0.25 + 0.5 * 8))


def test_time_out_terminal_stops_bootstrapping_at_every_episode_end():
    from mcrr_core.learn.td_loss import td_lambda_targets, time_outs_as_terminal

    gamma = 0.5
    reward = torch.tensor([[1.0, 2.0, 3.0], [0.5, 0.25, 0.0]])
    terminated = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])  # episode 1 timed out after 2 steps
    filled = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    q_next = torch.tensor([[10.0, 20.0, 30.0], [4.0, 8.0, 99.0]])
    ended = time_outs_as_terminal(terminated, filled)
    assert torch.equal(ended, torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]))
    y = td_targets(reward, ended, q_next, gamma)
    assert torch.allclose(y[1, :2], torch.tensor([0.5 + 0.5 * 4, 0.25]))  # no bootstrap from 8
    assert torch.equal(y[0], td_targets(reward, terminated, q_next, gamma)[0])  # a win is unchanged
    y_lam = td_lambda_targets(reward, ended, q_next, filled, gamma, 0.5)
    assert y_lam[1, 1].item() == 0.25 and y_lam[1, 0].item() == pytest.approx(0.5 + 0.5 * (0.5 * 4 + 0.5 * 0.25))
