"""Active selection: the GP against closed forms, the kernel, UCB, replay."""

import numpy as np
import pytest

from evaluation.active import aops as sel
from evaluation import policy_kernel
from evaluation.active import replay as selection_replay
from evaluation.active import synthetic as selection_synthetic


def test_one_policy_posterior_is_the_conjugate_normal_update():
  # Prior N(2, 4); 3 returns of mean 5 with noise variance 6: the evidence
  # is one observation of variance 2, so the gain is 4 / (4 + 2) = 2/3.
  mean, var = sel.gp_posterior([2.0], [[4.0]], [3], [5.0], 6.0)
  np.testing.assert_allclose(mean, [2.0 + 2.0 / 3.0 * 3.0])
  np.testing.assert_allclose(var, [4.0 - 16.0 / 6.0])


def test_two_policies_share_evidence_through_the_covariance():
  # K = [[1, .5], [.5, 1]], only policy 0 seen once (y = 1, noise 1):
  # C = 2, mean_1 = 0 + .5 / 2 * 1 = .25, var_1 = 1 - .25 / 2 = .875.
  mean, var = sel.gp_posterior([0.0, 0.0], [[1.0, 0.5], [0.5, 1.0]],
                               [1, 0], [1.0, np.nan], 1.0)
  np.testing.assert_allclose(mean, [0.5, 0.25])
  np.testing.assert_allclose(var, [0.5, 0.875])


def test_three_policies_match_the_hand_solved_system():
  k = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]])
  m = np.array([1.0, 0.0, -1.0])
  # Policies 0 and 2 seen (twice and once), noise 2: C = [[3, 0], [0, 4]].
  mean, var = sel.gp_posterior(m, k, [2, 0, 1], [4.0, 0.0, 3.0], 2.0)
  # alpha = [3 / 3, 4 / 4] = [1, 1]; mean = m + K[:, [0, 2]] @ alpha.
  np.testing.assert_allclose(mean, [1.0 + 2.0, 0.0 + 2.0, -1.0 + 2.0])
  # var_p = K_pp - sum_v K_pv^2 / C_vv.
  np.testing.assert_allclose(var, [2 - 4 / 3, 2 - 1 / 3 - 1 / 4, 2 - 4 / 4])


def test_no_returns_leave_the_prior():
  mean, var = sel.gp_posterior([1.0, 2.0], np.eye(2) * 3, [0, 0],
                               [np.nan, np.nan], 1.0)
  np.testing.assert_allclose(mean, [1.0, 2.0])
  np.testing.assert_allclose(var, [3.0, 3.0])


def test_pooled_noise_shrinks_the_sample_variance_to_the_prior():
  obs = sel.Observations(2)
  for y in (1.0, 3.0):  # squares about the mean 2: 1 + 1 = 2, 1 dof
    obs.add(0, y)
  obs.add(1, 10.0)  # one return: no within-policy information
  # (2 * 4 + 2) / (2 + 1)
  assert sel.pooled_noise_variance(obs, prior=4.0, prior_dof=2.0) == (
      pytest.approx(10.0 / 3.0))


def test_ucb_takes_the_highest_upper_bound_and_the_first_of_ties():
  assert sel.ucb_choice([1.0, 0.0], [0.0, 1.0], beta=2.0) == 1
  assert sel.ucb_choice([1.0, 0.0], [0.0, 0.04], beta=2.0) == 0
  assert sel.ucb_choice([1.0, 1.0], [1.0, 1.0], beta=1.0) == 0


def test_distances_are_mean_euclidean_and_the_kernel_is_matern_half():
  # Two states, three policies with 2-d actions.
  actions = np.array([[[0, 0], [3, 4], [0, 0]],
                      [[0, 0], [0, 1], [1, 0]]], np.float32)
  d = policy_kernel.action_distances(actions)
  np.testing.assert_allclose(d, [[0, 3, 0.5], [3, 0, 2.5 + np.sqrt(2) / 2],
                                 [0.5, 2.5 + np.sqrt(2) / 2, 0]], rtol=1e-6)
  assert policy_kernel.median_distance(d) == pytest.approx(3.0)
  np.testing.assert_allclose(policy_kernel.matern12(d, 2.0), np.exp(-d / 2))
  np.testing.assert_allclose(np.diag(policy_kernel.matern12(d)), 1.0)


def test_gp_uses_standardised_ope_as_its_prior_mean():
  ope = np.array([10.0, 20.0, 30.0])
  gp = sel.GPStrategy(ope, np.eye(3))
  mean, var = gp.posterior(sel.Observations(3))
  np.testing.assert_allclose(mean, ope)
  # amplitude + bias = 2 standardised units; std(ope) = sqrt(200/3).
  np.testing.assert_allclose(var, 2.0 * 200.0 / 3.0)
  assert gp.decide(sel.Observations(3)).pick == 2


def test_a_shared_offset_moves_every_policy():
  # Every OPE estimate is 100 too high; returns of policy 0 alone reveal it
  # to the kernel GP (bias term) but not to the independent one.
  ope = np.array([110.0, 120.0, 130.0])
  obs = sel.Observations(3)
  for _ in range(20):
    obs.add(0, 10.0)
  with_bias = sel.GPStrategy(ope, np.eye(3)).posterior(obs)[0]
  independent = sel.GPStrategy(ope, None).posterior(obs)[0]
  assert with_bias[2] < 100.0 < 129.0 < independent[2] + 1e-9
  assert independent[1] == pytest.approx(120.0)


def test_the_likeliest_prior_scale_matches_the_one_policy_closed_form():
  # One policy seen, residual r (standardised), prior variance k, noise s/n:
  # ybar ~ N(m, c k + s / n), log-likelihood -r^2 / (2 v) - log(v) / 2.
  k, noise, n = 1.0, 0.5, 5
  scales = (1.0, 4.0, 16.0)
  for r in (0.0, 0.5, 2.0, 3.0, 6.0):
    v = np.array(scales) * k + noise / n
    by_hand = scales[int(np.argmax(-r * r / (2 * v) - np.log(v) / 2))]
    got = sel.likeliest_prior_scale(
        np.zeros(1), np.full((1, 1), k), np.array([n]), np.array([r]), noise,
        scales)
    assert got == by_hand
  # Small residuals keep the prior, large ones widen it.
  assert sel.likeliest_prior_scale(np.zeros(1), np.ones((1, 1)), [5], [0.5],
                                   0.5, scales) == 1.0
  assert sel.likeliest_prior_scale(np.zeros(1), np.ones((1, 1)), [5], [6.0],
                                   0.5, scales) == 16.0
  # Nothing seen: the first scale.
  assert sel.likeliest_prior_scale(np.zeros(2), np.eye(2), [0, 0], [0, 0],
                                   0.5, scales) == 1.0
  with pytest.raises(sel.SelectionError, match='prior_scales'):
    sel.GPConfig(prior_scales=(1.0, -4.0))


def test_a_compressed_prior_widens_and_the_gp_explores():
  # The estimates' spread (about 3) is far below the values': the pick's
  # returns (mean 47) sit 18 above its estimate. A fixed prior credits that
  # to the pick and spends the next episode on it again; the likeliest
  # scale (16) widens the prior and the next episode goes elsewhere.
  ope = np.array([28.6, 20.0, 22.7, 21.6])
  corr = np.array([[1, .18, .3, .3], [.18, 1, .3, .3], [.3, .3, 1, .5],
                   [.3, .3, .5, 1]])
  obs = sel.Observations(4)
  for i in range(20):
    obs.add(0, 27.0 if i % 2 else 67.0)
  fixed = sel.GPStrategy(ope, corr, sel.GPConfig(prior_scales=(1.0,)))
  learned = sel.GPStrategy(ope, corr)
  assert fixed.decide(obs) == sel.Decision(pick=0, next=0)
  decision = learned.decide(obs)
  assert decision.pick == 0 and decision.next != 0
  # The learned posterior is the fixed-form posterior of the prior times 16.
  z = (ope - ope.mean()) / ope.std()
  ys = (np.array([27.0, 67.0]) - ope.mean()) / ope.std()
  noise = (2.0 * 1.0 + 20 * ys.var()) / (2.0 + 19)
  cov = corr + np.ones((4, 4))
  means = np.array([ys.mean(), 0, 0, 0])
  want, _ = sel.gp_posterior(z, 16 * cov, obs.counts, means, noise)
  got, _ = learned.posterior(obs)
  np.testing.assert_allclose(got, ope.mean() + ope.std() * want)


def test_uniform_runs_round_robin_in_ope_order_and_picks_the_best_mean():
  strategy = sel.UniformStrategy(np.array([1.0, 3.0, 2.0]))
  obs = sel.Observations(3)
  visits = []
  for y in (5.0, 9.0, 7.0, 5.0):
    decision = strategy.decide(obs)
    visits.append(decision.next)
    obs.add(decision.next, y)
  assert visits == [1, 2, 0, 1]
  assert strategy.decide(obs).pick == 2  # means: 0 -> 7, 1 -> 5, 2 -> 9


def test_unknown_strategy_and_missing_actions_are_refused():
  with pytest.raises(sel.SelectionError, match='unknown strategies'):
    sel.make_strategies(np.zeros(2), None, names=('bogus',))
  with pytest.raises(sel.SelectionError, match='actions'):
    sel.make_strategies(np.zeros(2), None, names=('a_ops',))


def _small_set():
  return selection_synthetic.synthetic_policy_set(
      num_policies=12, num_returns=20, num_states=20, seed=3)


def test_replay_is_deterministic_for_a_seed_and_changes_with_it():
  policy_set = _small_set()
  one = selection_replay.replay(policy_set, budget=15, repetitions=3,
                                subset=8, seed=7)
  two = selection_replay.replay(policy_set, budget=15, repetitions=3,
                                subset=8, seed=7)
  other = selection_replay.replay(policy_set, budget=15, repetitions=3,
                                  subset=8, seed=8)
  for name in sel.STRATEGIES:
    np.testing.assert_array_equal(one[name], two[name])
  assert any(not np.array_equal(one[n], other[n]) for n in sel.STRATEGIES)


def test_replay_regret_is_best_minus_pick_and_ope_is_flat():
  policy_set = _small_set()
  values = policy_set.true_values()
  regrets = selection_replay.replay(policy_set, budget=10, repetitions=1,
                                    subset=None, seed=0)
  ope_regret = values.max() - values[np.argmax(policy_set.ope)]
  np.testing.assert_allclose(regrets['ope'][0], ope_regret)
  # At budget 0 every strategy picks by OPE (the GP's prior mean).
  for name in sel.STRATEGIES:
    assert regrets[name][0, 0] == pytest.approx(ope_regret)
    assert (regrets[name] >= -1e-12).all()


def test_uniform_with_exact_returns_finds_the_best_after_one_round():
  # Returns without noise: one episode each reveals every value.
  values = np.array([3.0, 1.0, 4.0, 2.0])
  policy_set = selection_replay.make_policy_set(
      np.repeat(values[:, None], 5, axis=1), np.array([4.0, 3.0, 2.0, 1.0]))
  regrets = selection_replay.replay(policy_set, budget=4, repetitions=1,
                                    subset=None, strategies=('uniform',))
  # Visits in OPE order 0, 1, 2, 3: picks 0 (3), 0, 2 (4), 2.
  np.testing.assert_allclose(regrets['uniform'][0], [1, 1, 1, 0, 0])


def test_summary_has_the_cli_shape():
  policy_set = _small_set()
  summary = selection_replay.summarise(selection_replay.replay(
      policy_set, budget=5, repetitions=4, subset=6, seed=0))
  assert summary['budget'] == [0, 1, 2, 3, 4, 5]
  assert set(summary['strategies']) == set(sel.STRATEGIES)
  for curves in summary['strategies'].values():
    assert len(curves['mean_regret']) == 6
    assert len(curves['median_regret']) == 6


def test_bad_policy_sets_are_refused_in_one_sentence():
  with pytest.raises(selection_replay.ReplayError, match=r'\[P, M\]'):
    selection_replay.make_policy_set(np.zeros(3), np.zeros(3))
  with pytest.raises(selection_replay.ReplayError, match='one OPE estimate'):
    selection_replay.make_policy_set(np.zeros((3, 2)), np.zeros(2))
  with pytest.raises(selection_replay.ReplayError, match=r'\[S, 3, A\]'):
    selection_replay.make_policy_set(np.zeros((3, 2)), np.zeros(3),
                                     actions=np.zeros((4, 2, 1)))


def test_the_report_figures_draw_one_line_per_strategy_or_nothing():
  from evaluation.active import figures as selection_figures  # pylint: disable=g-import-not-at-top
  summary = selection_replay.summarise(selection_replay.replay(
      _small_set(), budget=5, repetitions=3, subset=6, seed=0))
  fig = selection_figures.regret_vs_budget(summary)
  assert len(fig.axes[0].get_lines()) == len(sel.STRATEGIES)
  assert selection_figures.regret_vs_budget(None) is None
  live = {'episodes': 3, 'pick': 'b', 'episodes_per_policy': {'a': 1, 'b': 2}}
  bars = selection_figures.live_allocation(live).axes[0].patches
  assert sorted(b.get_width() for b in bars) == [1, 2]
  assert selection_figures.live_allocation({}) is None


def test_data_distance_is_the_mean_euclidean_distance_from_the_logged_action():
  # Two states, two policies, 2-D actions. Policy 0 acts as logged on state
  # 0 and 3-4-5 away on state 1; policy 1 is the data exactly.
  data = np.array([[0.0, 0.0], [1.0, 1.0]])
  actions = np.array([[[0.0, 0.0], [0.0, 0.0]],
                      [[-2.0, 5.0], [1.0, 1.0]]])
  np.testing.assert_allclose(policy_kernel.data_distances(actions, data),
                             [2.5, 0.0])
  with pytest.raises(policy_kernel.PolicyKernelError, match='same S states'):
    policy_kernel.data_distances(actions, data[:1])
  with pytest.raises(policy_kernel.PolicyKernelError, match='NaN'):
    policy_kernel.data_distances(actions, np.array([[0.0, np.nan],
                                                    [1.0, 1.0]]))
  # The state sample is fixed by its seed and never repeats a row.
  index = policy_kernel.sample_index(50, 20, seed=3)
  assert len(set(index.tolist())) == 20 and (np.diff(index) > 0).all()
  np.testing.assert_array_equal(index, policy_kernel.sample_index(50, 20, 3))
