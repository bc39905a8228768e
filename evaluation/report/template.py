"""The jinja2 template of report/index.html: one file, no network, sortable."""

# Kept as a module (not a data file) so it installs with the package as is.
TEMPLATE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>OHS report: {{ r.task or 'unknown task' }}</title>
<style>
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif;
  margin: 24px auto; max-width: 1180px; color: #212121; font-size: 14px;
  line-height: 1.45; padding: 0 16px; }
h1 { font-size: 22px; margin-bottom: 4px; }
h2 { font-size: 18px; margin-top: 34px; border-bottom: 1px solid #e0e0e0;
  padding-bottom: 4px; }
.meta { color: #616161; font-size: 13px; }
.card { border: 1px solid #c8e6c9; background: #f1f8e9; border-radius: 6px;
  padding: 12px 16px; margin: 16px 0; }
.card.warn { border-color: #ffe0b2; background: #fff8e1; }
.card.note { border-color: #bbdefb; background: #e3f2fd; }
.card .pick { font-size: 17px; }
code { background: #f5f5f5; padding: 1px 4px; border-radius: 3px; }
table { border-collapse: collapse; margin: 8px 0 4px; font-size: 12.5px; }
th, td { border-bottom: 1px solid #eeeeee; padding: 3px 8px; text-align: right;
  white-space: nowrap; }
th { background: #fafafa; position: sticky; top: 0; }
th.l, td.l { text-align: left; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th:hover { background: #eeeeee; }
th.asc::after { content: " \25B2"; font-size: 9px; }
th.desc::after { content: " \25BC"; font-size: 9px; }
tr.best td { font-weight: 600; }
.scroll { overflow-x: auto; max-height: 640px; overflow-y: auto; }
.figs { display: flex; flex-wrap: wrap; gap: 10px 28px;
  align-items: flex-start; }
.fig { margin: 12px 0 18px; max-width: 100%; }
.fig img { max-width: 100%; border: 1px solid #f0f0f0; display: block; }
.caption { color: #424242; font-size: 13px; max-width: 900px; }
.fig .caption { max-width: var(--w, 900px); }
.swatch { display: inline-block; width: 10px; height: 10px;
  margin-right: 4px; border-radius: 2px; }
.muted { color: #9e9e9e; }
.why { margin: 4px 0; }
td.desc { white-space: normal; min-width: 200px; max-width: 280px; }
.unconv { color: #e65100; font-weight: 600; }
tr.unconverged td { background: #fff3e0; }
</style>
</head>
<body>
{% macro algo(a) -%}
<span class="swatch" style="background: {{ colours[a] }}"></span>{{ name(a) }}
{%- endmacro %}
<h1>Offline hyperparameter selection: {{ r.task or 'unknown task' }}</h1>
<div class="meta">
grid <code>{{ r.grid }}</code> &middot; discount {{ r.discount }} &middot;
dataset <code>{{ r.dataset_path }}</code>{% if summary %} ({{ summary }}){% endif %}
&middot; created {{ r.created }}<br>
{{ r.counts.policies }} policies,{% if 'orl' in critics or trained %} {{ r.counts.with_orl }} with ORL statistics,{% endif %}
{{ r.counts.with_ope }} with OPE (FQE) statistics,{% if r.counts.get('with_model') %} {{ r.counts.with_model }} with a model-based V(s0),{% endif %}
{{ r.counts.with_ground_truth }} with ground truth.{% set fit = r.run.get('model_fit') %}{% if fit %}
The dynamics model: {{ fit.steps }} updates{% if fit.get('seconds') is not none %} in {{ '%.1f'|format(fit.seconds / 60) }} min{% endif %}, mean validation log-likelihood
{{ '%.2f'|format(fit.mean_validation_log_likelihood) }} nats per held-out transition
({{ fit.validation_episodes }} of {{ fit.train_episodes + fit.validation_episodes }} episodes held out).{% endif %}
{% if r.stages %}<br>Wall time per stage (first start to last finish; stages
overlap):{% for s in r.stages %} {{ s.stage }} {{ '%.1f'|format(s.span_minutes) }} min
({{ s.tasks }} tasks, {{ '%.0f'|format(s.mean_task_seconds) }} s each{% if s.kind == 'model' and fit and fit.get('seconds') is not none and fit.seconds > s.mean_task_seconds + 60 %}: the kept model loaded, its fit took {{ '%.1f'|format(fit.seconds / 60) }} min{% endif %}{% if s.get('cpu_minutes') is not none %}, {{ '%.1f'|format(s.cpu_minutes) }} CPU min{% endif %}{% if s.get('peak_rss_mib') %}, peak {{ '%.0f'|format(s.peak_rss_mib) }} MiB per process{% endif %}){{ ',' if not loop.last else '.' }}{% endfor %}{% endif %}
</div>

{% if notes %}
<div class="card note" id="notes">{% for n in notes %}{{ n }}{{ ' ' if not loop.last }}{% endfor %}</div>
{% endif %}

{% if r.partial %}
<div class="card warn" id="partial">
<b>Partial report: the sweep is still running</b> ({{ r.partial.finished }} of
{{ r.partial.tasks }} tasks finished so far). This page is rewritten about every
minute as results arrive; every number below may still change.
</div>
{% endif %}

{% if r.ground_truth_reliability and r.ground_truth_reliability.warning %}
<div class="card warn" id="gt-reliability">
<b>Unreliable ground truth.</b> {{ r.ground_truth_reliability.warning }}
</div>
{% endif %}

{% if r.failed_tasks %}
<div class="card warn" id="failed-tasks">
<b>{{ r.failed_tasks|length }} task(s) failed for good</b>; their policies lack
what those tasks would have measured. Rerunning the same command retries none
of them: fix the cause, then start a new run (--new_run).
<ul>{% for t in r.failed_tasks %}
<li><code>{{ t.task_id }}</code>: {{ t.error }}</li>{% endfor %}
</ul>
</div>
{% endif %}

{% if rec %}
<div class="card">
<div class="pick">Recommended policy: <b><code>{{ rec.policy.policy_id }}</code></b>
({{ algo(rec.policy.algorithm) }},
{% if external(rec.policy.algorithm) %}trained elsewhere{% else %}{{ rec.policy.learner_steps }} learner steps{% endif %}),
picked by <b>{{ rec.strategy or 'ORL V(s0)' }}</b>:
{{ critic_name(rec.critic) }} {{ label(rec.statistic) }} = {{ fmt(rec.policy.estimate) }}{% if rec.policy.interval %},
<span id="pick-interval">{{ interval_text(rec.policy.interval, rec.confidence) }}</span>{% endif %}{% if rec.policy.model_v_s0 is not none %};
<span id="pick-model">model-based {{ label(rec.statistic) }} = {{ fmt(rec.policy.model_v_s0) }} (members' spread {{ fmt(rec.policy.model_v_s0_std) }}{% if rec.strategy == 'model_mean' and rec.policy.get('score_interval') %}, {{ interval_text(rec.policy.score_interval, model_confidence) }} for one more member{% endif %})</span>{% endif %}{% if rec.policy.get('value_interval') %};
<span id="pick-value">its value, from both estimators together: {{ interval_text(rec.policy.value_interval) }}</span>{% endif %}.
</div>
<div class="why" id="why">{{ rec.why }}</div>
{% if rec.policy.converged == false %}
<div><span class="unconv">FQE did not converge for this policy</span> (it
stopped at its cap of {{ rec.policy.fqe_steps }} updates), so its estimate may
still move.</div>
{% endif %}
<div id="decision">{% if rec.decision.settled == false %}<b>{{ rec.decision.sentence }}</b>
Shortlist: {% for i in rec.decision.shortlist %}<code>{{ i }}</code>{{ ', ' if not loop.last else '.' }}{% endfor %}
Run <code>{{ rec.decision.command }}</code>{% if r.run.get('workdir') %} (WORKDIR: this report's sweep,
<code>{{ r.run.get('workdir') }}</code>){% endif %}.{% else %}{{ rec.decision.sentence }}{% endif %}</div>
{% if not external(rec.policy.algorithm) %}<div>Hyperparameters: <code>{{ hp(rec.policy.hparams) }}</code></div>{% endif %}
{% if r.best_policy %}
<div>With ground truth: its actual value is {{ fmt(rec.policy.actual_value) }};
the best policy, <code>{{ r.best_policy.policy_id }}</code>, has
{{ fmt(r.best_policy.actual_value) }} (regret {{ fmt(rec.policy.regret) }},
normalised {{ fmt(rec.policy.normalized_regret) }}).</div>
{% endif %}
<table class="sortable" id="top_k_table">
<thead><tr><th>rank</th><th class="l">policy</th><th class="l">algorithm</th>
{% if trained %}<th class="l">hyperparameters</th><th>learner steps</th>{% endif %}
<th>{{ critic_name(rec.critic) }} {{ label(rec.statistic) }}</th>
<th class="l">{{ interval_name(rec.confidence) }}</th>{% if rec.top_k[0].model_v_s0 is not none %}<th>model {{ label(rec.statistic) }}</th><th>members' spread</th>{% endif %}<th>score</th>
<th class="l">FQE converged</th>
{% if r.best_policy %}<th>actual value</th><th>regret</th>{% endif %}</tr></thead>
<tbody>
{% for t in rec.top_k %}
<tr{% if t.converged == false %} class="unconverged"{% endif %}><td data-v="{{ t.rank }}">{{ t.rank }}</td><td class="l"><code>{{ t.policy_id }}</code></td>
<td class="l">{{ algo(t.algorithm) }}</td>
{% if trained %}<td class="l">{{ hp(t.hparams) }}</td>{{ steps_cell(t.algorithm, t.learner_steps) }}{% endif %}
{{ num(t.estimate) }}<td class="l">{{ interval_text(t.interval) }}</td>{% if rec.top_k[0].model_v_s0 is not none %}{{ num(t.model_v_s0) }}{{ num(t.model_v_s0_std) }}{% endif %}{{ num(t.score) }}
{{ converged_cell(t) }}
{% if r.best_policy %}{{ num(t.actual_value) }}{{ num(t.regret) }}{% endif %}</tr>
{% endfor %}
</tbody></table>
</div>
{% else %}
<div class="card warn">No policy has statistics yet, so none can be
recommended; render the report again when learners have written snapshots.</div>
{% endif %}

{% if r.mode == 'selection_only' %}
<div class="card warn"><b>Selection only.</b> No policy has an actual value
(ground truth from running it in the environment), so no metric (Spearman rank
correlation, regret@k, absolute error, over-estimation) can be computed. The
policies are ranked below by every statistic and by every selection strategy;
the recommended pick, shown with its interval, is the first by the
recommendation's strategy.</div>
{% endif %}

{% if r.convergence.n_not_converged %}
<div class="card warn" id="convergence"><b>FQE did not converge for
{{ r.convergence.n_not_converged }} of {{ r.convergence.n_reported }} policies</b>:
it stopped at its cap of updates, so their OPE estimates may still move; the
tables mark them <span class="unconv">not converged</span>.
{% for u in r.convergence.not_converged %}<code>{{ u.policy_id }}</code> ({{ u.fqe_steps }} steps){{ ', ' if not loop.last else '.' }}{% endfor %}
</div>
{% endif %}

<h2>Selection strategies compared</h2>
<p class="caption">Each strategy scores every policy from its FQE estimates
(mean V(s0) over the bootstrap replicates, their spread{% if 'orl' in critics %}, the learner's own
V(s0){% endif %}){% if 'model' in critics %} or its model-based V(s0) (rollouts in the dynamics
ensemble, and its members' spread){% endif %} and picks the highest score; the bold row is the one the
recommendation uses. {% if r.mode != 'selection_only' %}Normalised regret@k
is the best actual value minus the best among the strategy's top k, over the
best value, over all policies and within each algorithm. Over all policies,
worst@k is the lowest actual value among its top k and SharpeRatio@k (SCOPE-RL)
the best of them minus the data's mean discounted return, over their standard
deviation.{% else %}Regret
needs ground truth, which this report has none of.{% endif %}
{% if calibration_all.n_policies %}<span id="calibration-note">Calibration:
{{ calibration_all.n_inside }} of {{ calibration_all.n_policies }} policies
({{ '%.0f'|format(100 * calibration_all.share_inside) }}%) have their actual
value inside their {{ interval_name(r.calibration.confidence) }}{% for g in r.algorithms if r.calibration.by_algorithm[g].n_policies %}{{ ' (' if loop.first else ', ' }}{{ name(g) }} {{ r.calibration.by_algorithm[g].n_inside }} of {{ r.calibration.by_algorithm[g].n_policies }}{{ ')' if loop.last }}{% endfor %}.</span>{% endif %}{% set dc = r.calibration.get('default') %}{% if dc and dc.by_algorithm.get('all', {}).get('n_policies') %}
<span id="default-calibration-note">The default's intervals of a policy's value ({{ dc.interval }}) hold the actual value for
{{ dc.by_algorithm.all.n_inside }} of {{ dc.by_algorithm.all.n_policies }} policies{% if dc.candidates.n_policies %}, {{ dc.candidates.n_inside }} of the {{ dc.candidates.n_policies }} bootstrap candidates{% endif %}.</span>{% endif %}</p>
<div class="scroll"><table class="sortable" id="strategies_table">
<thead><tr><th class="l">strategy</th><th class="l">scores by</th>
<th class="l">pick</th><th class="l">algorithm</th><th>OPE V(s0)</th>
<th class="l">{{ interval_name(r.calibration.confidence) }}</th>{% if 'model' in critics %}<th>model V(s0)</th>{% endif %}<th>score</th>
{% if r.mode != 'selection_only' %}<th>actual value</th>
{% for g in strategy_groups %}{% for k in strategy_ks %}<th>{{ name(g) }}<br>norm. regret@{{ k }}</th>{% endfor %}{% endfor %}
<th>worst@{{ r.k|max }}</th><th>SharpeRatio@{{ r.k|max }}</th>{% endif %}</tr></thead>
<tbody>
{% for s in r.strategies %}
<tr{% if s.recommended and rec and not rec.fallback %} class="best"{% endif %}>
<td class="l">{{ s.name }}</td><td class="l desc">{{ s.description }}</td>
<td class="l">{% if s.pick %}<code>{{ s.pick.policy_id }}</code>{% else %}-{% endif %}</td>
<td class="l">{% if s.pick %}{{ algo(s.pick.algorithm) }}{% endif %}</td>
{{ num(s.pick.estimate if s.pick else None) }}
<td class="l">{{ interval_text(s.pick.interval if s.pick else None) }}</td>
{% if 'model' in critics %}{{ num(s.pick.model_v_s0 if s.pick else None) }}{% endif %}{{ num(s.pick.score if s.pick else None) }}
{% if r.mode != 'selection_only' %}{{ num(s.pick.actual_value if s.pick else None) }}
{% for g in strategy_groups %}{% for k in strategy_ks %}{{ num(s.regret[g].normalized_regret_at_k[k|string]) }}{% endfor %}{% endfor %}
{{ num(s.regret['all'].get('worst_at_k', {}).get((r.k|max)|string)) }}{{ num(s.regret['all'].get('sharpe_ratio_at_k', {}).get((r.k|max)|string)) }}{% endif %}</tr>
{% endfor %}
</tbody></table></div>

{% if r.mode != 'selection_only' %}
<h2>How far each statistic's pick is from the best policy</h2>
<p class="caption">Each (critic, statistic) picks the policy it ranks first.
Regret is the best actual value ({{ fmt(r.best_policy.actual_value) }}, policy
<code>{{ r.best_policy.policy_id }}</code>) minus the pick's actual value;
normalised regret divides by the best value. Metrics use the
{{ r.counts.with_ground_truth }} policies with ground truth.</p>
<div class="scroll"><table class="sortable" id="picks_table">
<thead><tr><th class="l">critic</th><th class="l">statistic</th>
<th class="l">pick</th><th class="l">algorithm</th><th>estimate</th>
<th>actual value</th><th>regret</th><th>normalised regret</th>
<th>Spearman (all)</th><th>norm. regret@5 (all)</th></tr></thead>
<tbody>
{% for s in r.selection %}
<tr{% if rec and (s.critic, s.statistic, s.policy_id) == (rec.critic, rec.statistic, rec.policy.policy_id) %} class="best"{% endif %}>
<td class="l">{{ critic_name(s.critic) }}</td><td class="l">{{ label(s.statistic) }}</td>
<td class="l"><code>{{ s.policy_id or '-' }}</code></td>
<td class="l">{% if s.algorithm %}{{ algo(s.algorithm) }}{% endif %}</td>
{{ num(s.estimate) }}{{ num(s.actual_value) }}{{ num(s.regret) }}{{ num(s.normalized_regret) }}
{{ num(s.spearman_all) }}{{ num(s.regret5_all) }}</tr>
{% endfor %}
</tbody></table></div>
{% endif %}

{% if figures %}
<h2>Figures</h2>
<div class="figs">
{% for f in figures %}
<div class="fig" id="{{ f.name }}" style="--w: {{ f.width }}px">
<img alt="{{ f.title }}" width="{{ f.width }}" src="data:image/png;base64,{{ f.data }}">
<div class="caption"><b>{{ f.title }}.</b> {{ f.caption }}
<span class="muted">({{ f.file }})</span></div>
</div>
{% endfor %}
</div>
{% endif %}

{% if r.metrics %}
<h2>Metrics</h2>
<p class="caption">Per critic, statistic and algorithm ("all" ranks every
policy together). Intervals are {{ (100 * r.bootstrap.confidence)|round|int }}%
bootstrap percentile intervals over the policy set
({{ r.bootstrap.resamples }} resamples). td_err ranks ascending (lower is
better). Ties: Spearman gives tied policies their average rank; top-k and
picks take the policy listed first (by policy id). Soft OPC's best threshold
(used in the figures) is {% for c, k in r.soft_opc_best_threshold.items() %}
{{ critic_name(c) }} {{ label(k) if k else '-' }}{{ ', ' if not loop.last }}
{% endfor %} by Spearman over all policies, a choice that needs ground truth.
Click a column to sort.</p>
<div class="scroll"><table class="sortable" id="metrics_table">
<thead><tr><th class="l">critic</th><th class="l">statistic</th>
<th class="l">algorithm</th><th>n</th><th>Spearman</th><th>CI low</th>
<th>CI high</th>
{% for k in r.k %}<th>regret@{{ k }}</th><th>norm. regret@{{ k }}</th>{% endfor %}
<th>norm. median regret</th><th>abs error</th><th>over-estimation</th></tr></thead>
<tbody>
{% for m in r.metrics %}
<tr><td class="l">{{ critic_name(m.critic) }}</td><td class="l">{{ label(m.statistic) }}</td>
<td class="l">{{ name(m.algorithm) }}</td><td>{{ m.n_policies }}</td>
{{ num(m.spearman) }}{{ num(m.spearman_ci[0]) }}{{ num(m.spearman_ci[1]) }}
{% for k in r.k %}{{ num(m.regret_at_k[k|string]) }}{{ num(m.normalized_regret_at_k[k|string]) }}{% endfor %}
{{ num(m.normalized_median_regret) }}{{ num(m.abs_error) }}{{ num(m.overestimation) }}</tr>
{% endfor %}
</tbody></table></div>
{% endif %}

<h2>Policies</h2>
<p class="caption">Every policy found so far, with its statistics {% if 'orl' in critics %}from both
critics{% else %}from the FQE critic (OPE){% endif %} and, where run, its actual value (mean discounted return over
ground-truth episodes, &plusmn; standard error). OPE V(s0) is the mean over
FQE's bootstrap replicates, with their interval; FQE steps are the updates its
critics took, and a policy whose FQE stopped at the cap before converging is
marked <span class="unconv">not converged</span>. Distance from the data: the
mean Euclidean distance between the policy's action and the logged one on 1000
dataset states (the default strategy trusts FQE only on the nearer half). Also in
policies.csv.</p>
<div class="scroll"><table class="sortable" id="policies_table">
<thead><tr><th class="l">policy</th><th class="l">algorithm</th>
{% if trained %}<th class="l">hyperparameters</th><th>learner steps</th>{% endif %}<th>actual value</th>
<th>&plusmn;</th><th>episodes</th><th>OPE V(s0)</th>
<th class="l">{{ interval_name(r.calibration.confidence) }}</th><th>FQE steps</th>
<th class="l">FQE converged</th><th>distance from the data</th>
{% for c, k in columns %}<th>{{ critic_name(c) }} {{ label(k) }}</th>{% endfor %}</tr></thead>
<tbody>
{% for p in policies %}{% set f = fqe(p) %}
<tr{% if f.converged == false %} class="unconverged"{% endif %}><td class="l"><code>{{ p.policy_id }}</code></td>
<td class="l">{{ algo(p.algorithm) }}</td>
{% if trained %}<td class="l">{{ hp(p.hparams) }}</td>{{ steps_cell(p.algorithm, p.learner_steps) }}{% endif %}
{{ num(p.actual_value) }}{{ num(p.actual_value_stderr) }}<td>{{ p.gt_episodes or 0 }}</td>
{{ num(p.statistic('ope', 'v_s0')) }}<td class="l">{{ interval_text(interval(p)) }}</td>
{{ num(f.fqe_steps) }}{{ converged_cell(f) }}{{ num(p.data_distance) }}
{% for c, k in columns %}{{ num(p.statistic(c, k)) }}{% endfor %}</tr>
{% endfor %}
</tbody></table></div>

<h2>Rank of each policy by every statistic</h2>
<p class="caption">1 is the policy the statistic would pick; blank where the
statistic is missing (for example FQE not finished).</p>
<div class="scroll"><table class="sortable" id="ranks_table">
<thead><tr><th class="l">policy</th><th class="l">algorithm</th>
{% if r.mode != 'selection_only' %}<th>actual rank</th>{% endif %}
{% for c, k in columns %}<th>{{ critic_name(c) }} {{ label(k) }}</th>{% endfor %}</tr></thead>
<tbody>
{% for p in policies %}
<tr><td class="l"><code>{{ p.policy_id }}</code></td><td class="l">{{ name(p.algorithm) }}</td>
{% if r.mode != 'selection_only' %}{{ num(actual_ranks.get(p.policy_id)) }}{% endif %}
{% for c, k in columns %}{{ num(ranks[c][k].get(p.policy_id)) }}{% endfor %}</tr>
{% endfor %}
</tbody></table></div>

<p class="meta">Files beside this page: report.json (the contract other tools
read), policies.csv, metrics.csv, strategies.csv and the figures as PNGs.</p>

<script>
(function () {
  function key(cell) {
    var v = cell.getAttribute('data-v');
    if (v === null) { v = cell.textContent.trim(); }
    var x = parseFloat(v);
    return (v !== '' && !isNaN(x) && isFinite(v)) ? x : v.toLowerCase();
  }
  document.querySelectorAll('table.sortable th').forEach(function (th) {
    th.addEventListener('click', function () {
      var table = th.closest('table'), body = table.tBodies[0];
      var col = th.cellIndex, asc = !th.classList.contains('asc');
      table.querySelectorAll('th').forEach(function (h) {
        h.classList.remove('asc', 'desc'); });
      th.classList.add(asc ? 'asc' : 'desc');
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = key(a.cells[col]), y = key(b.cells[col]);
        if (x === '' || y === '') { return (x === '') - (y === ''); }
        var d = (typeof x === 'number' && typeof y === 'number') ? x - y :
            String(x).localeCompare(String(y));
        return asc ? d : -d;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
})();
</script>
</body>
</html>
"""
