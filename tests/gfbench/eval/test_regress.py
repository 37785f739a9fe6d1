"""gfbench regress: a run passes its own baseline, an injected regression fails it, and the
baseline file's rules are the ones it states.

The fast tests use the default profile with one seed against a baseline made here (those of
both INSs, --ins gf,gyro, the short test profile); the slow one runs every bundled profile
against the repo's baseline.
The paired check's tests (the suite judged per metric) replay the repo baseline's own runs
as score documents, changed as a test says, in place of flying them (fake_runs): the whole
command, table, JUnit XML and exit status, in milliseconds; a slow one flies a real change.
"""
import math
import random
import shutil
import xml.etree.ElementTree as ET
from dataclasses import replace

import pytest

from bench.profile import DEFAULT_PROFILE, list_profiles
from gfbench.cli import main as cli
from gfbench.eval import paired
from gfbench.eval import regress as regress_module
from gfbench.eval.baseline import BASELINE_FILE, BaselineError, Tolerance, load, save
from gfbench.eval.regress import DEFAULT_SEEDS, Outcome, judge, junit
from gfbench.eval.score import score
from gfbench.offline import pipeline
from gfbench.offline.runs import run_offline
from helpers import offline_run


def regress(tmp, *extra, junit='junit.xml'):
    args = ['regress', DEFAULT_PROFILE, '--seed', '1', '--baseline', str(tmp / 'baseline.toml'),
            '--junit', str(tmp / junit), '--workers', '1', *extra]
    return cli.main(args), ET.parse(tmp / junit).getroot()


@pytest.fixture(scope='module')
def made(tmp_path_factory):
    """A baseline of the default profile, seed 1, with the default settings."""
    offline_run(1)          # the truth, flown once for the whole test session
    tmp = tmp_path_factory.mktemp('regress')
    status, _ = regress(tmp, '--update-baseline', junit='made.xml')
    assert status == 0
    return tmp


def cases(root):
    """The per-run test cases (the paired check's are in a suite of their own)."""
    return root.find("testsuite[@name='gfbench regress']").findall('testcase')


def paired_cases(root):
    return root.find("testsuite[@name='gfbench regress paired']").findall('testcase')


def test_an_unchanged_run_passes_its_baseline(made, capsys):
    """Runs are bit-identical, so the run that made the baseline passes it."""
    status, root = regress(made)
    assert status == 0
    (case,) = cases(root)
    assert case.get('classname') == f"regress.{DEFAULT_PROFILE}" and case.get('name') == 'seed 1'
    assert case.find('failure') is None and case.find('error') is None
    assert '1 of 1 runs ok' in capsys.readouterr().out


def test_an_injected_regression_fails(made, capsys):
    """The paper's GPS-only filter on this flight loses heading on the straight legs (FACTS):
    the run regresses, the test case fails, and the table says which metrics and why."""
    status, root = regress(made, '--filter', 'paper', junit='paper.xml')
    assert status == 1
    (case,) = cases(root)
    failure = case.find('failure')
    assert failure is not None and 'rms_heading_deg' in failure.text
    out = capsys.readouterr().out
    assert 'REGRESSED' in out and 'rms_heading_deg' in out


def test_a_run_missing_from_the_baseline_fails(made, tmp_path):
    """A (profile, seed) the baseline does not hold is a failed case, not a silent pass."""
    base = load(made / 'baseline.toml')
    doc = score(offline_run(1)[2])
    (case,) = judge(base, [Outcome(DEFAULT_PROFILE, 2, doc, None, 0.0)])
    assert case.status == 'missing' and case.failed
    junit([case], {}, tmp_path / 'j.xml')
    failure = ET.parse(tmp_path / 'j.xml').getroot().find('.//testcase/failure')
    assert failure.get('message') == 'not in the baseline'


def test_seeds_given_in_several_options_all_run(made):
    """--seed 1 --seed 2 is --seed 1 2 (argparse would keep only the last): two cases, seed 2
    missing from this baseline of seed 1, so the whole run fails."""
    status, root = regress(made, '--seed', '2', junit='two.xml')
    assert status == 1
    assert [(c.get('name'), c.find('failure') is None) for c in cases(root)] == \
        [('seed 1', True), ('seed 2', False)]


def test_a_run_named_twice_is_refused_before_anything_flies(made, capsys):
    """Twice the same (profile, seed) would fly twice and be judged against one entry."""
    for twice in ([DEFAULT_PROFILE, '--seed', '1', '1'], [DEFAULT_PROFILE, DEFAULT_PROFILE]):
        assert cli.main(['regress', *twice, '--junit', str(made / 'x.xml')]) == 2
        assert 'is given twice' in capsys.readouterr().err
    assert not (made / 'x.xml').exists()


def test_tolerances_judge_as_the_file_states():
    """worse-only: a change for the worse beyond absolute + relative x |baseline| regresses,
    within it passes; a change for the better is never a regression."""
    higher = Tolerance('m', 'rms.x', 'higher', relative=0.1, absolute=0.05)
    allowed = 0.05 + 0.1 * 2.0
    assert higher.verdict(2.0, 2.0 + allowed * 1.01) == 'regressed'
    assert higher.verdict(2.0, 2.0 + allowed * 0.99) == 'ok'
    assert higher.verdict(2.0, 2.0 - allowed * 1.01) == 'improved'
    assert higher.verdict(2.0, None) == 'regressed'         # NaN: the metric broke
    lower = Tolerance('m', 'x', 'lower', relative=0.0, absolute=0.1)
    assert lower.verdict(0.5, 0.35) == 'regressed' and lower.verdict(0.5, 0.9) == 'improved'
    away = Tolerance('nis', 'nis_mean', 'away', relative=0.1, absolute=0.3, target=6.0)
    # from 7 the distance to 6 (1.0) may grow by 0.3 + 0.1 x 1.0, to 1.4, on either side
    assert away.verdict(7.0, 7.39) == 'ok' and away.verdict(7.0, 7.41) == 'regressed'
    assert away.verdict(7.0, 4.65) == 'ok' and away.verdict(7.0, 4.55) == 'regressed'
    assert away.verdict(7.0, 6.0) == 'improved'
    flag = Tolerance('diverged', 'diverged', 'true', 0.0, 0.0)
    assert flag.verdict(False, True) == 'regressed' and flag.verdict(True, False) == 'improved'
    assert flag.verdict(False, False) == 'ok'


def test_a_bad_baseline_file_names_the_key(tmp_path):
    bad = tmp_path / 'bad.toml'
    bad.write_text('[tolerance.rms]\npath = "rms.x"\nworse = "bigger"\nrelative = 0.1\n'
                   'absolute = 0.1\n')
    with pytest.raises(BaselineError, match=r"bad\.toml: tolerance\.rms\.worse: expected one of"):
        load(bad)
    bad.write_text('[tolerance.rms]\npath = "rms.x"\nworse = "higher"\nrelative = 0.1\n'
                   'absolute = 0.1\n[runs.p.1]\ngrade = "paper"\nfilter = "paper"\n')
    with pytest.raises(BaselineError, match=r"runs\.p\.1: missing rms"):
        load(bad)
    with pytest.raises(BaselineError, match='--update-baseline'):
        load(tmp_path / 'absent.toml')


def test_the_repo_baseline_covers_every_profile_and_default_seed():
    """Of both INSs: `regress --ins gf,gyro` finds every entry it needs."""
    base = load(BASELINE_FILE)
    expected = {(name, seed) for name, _, _ in list_profiles() for seed in DEFAULT_SEEDS}
    for ins in ('gf', 'gyro'):
        assert expected <= set(base.runs_of(ins)), ins
        for key, entry in base.runs_of(ins).items():
            assert all(isinstance(entry[t.metric], bool) or math.isfinite(entry[t.metric])
                       for t in base.tolerances), (key, ins)


# -- both INSs ----------------------------------------------------------------------------
@pytest.fixture(scope='module')
def both(short_profile, tmp_path_factory):
    """A baseline of the short profile, seed 1, made with --ins gf,gyro; (folder, its
    command-line start)."""
    tmp = tmp_path_factory.mktemp('regress-both')
    args = ['regress', short_profile.path, '--seed', '1', '--baseline', str(tmp / 'b.toml'),
            '--workers', '1']
    assert cli.main([*args, '--ins', 'gf,gyro', '--update-baseline', '--junit',
                     str(tmp / 'made.xml')]) == 0
    return tmp, args


def run_both(both, *extra, junit='both.xml'):
    tmp, args = both
    status = cli.main([*args, '--junit', str(tmp / junit), *extra])
    return status, cases(ET.parse(tmp / junit).getroot())


def test_both_inss_are_judged_each_against_its_own_entry(both, short_profile, capsys):
    """One run flies both INSs: the baseline holds an entry of each (the gyro one with its
    gyro grade); the unchanged run passes both, a case each, the gyro one named so. The GF
    entry is the GF-only run's, bit for bit (the gyro INS changes nothing of the GF-INS's
    sensors or GPS), so --ins absent judges as before: one case, no INS column."""
    base = load(both[0] / 'b.toml')
    key = (short_profile.name, 1)
    assert base.runs_of('gyro')[key]['gyro_grade'] == 'consumer'
    assert base.runs[key] == base.metrics_of(score(run_offline(short_profile, 1)))
    status, got = run_both(both, '--ins', 'gf,gyro')
    out = capsys.readouterr().out
    assert status == 0, out
    assert [(c.get('name'), c.find('failure')) for c in got] == [('seed 1', None),
                                                                ('seed 1 gyro', None)]
    assert '2 of 2 runs ok (1 gf + 1 gyro)' in out and 'paired check of the gyro INS' in out
    status, got = run_both(both, junit='gf.xml')
    out = capsys.readouterr().out
    assert status == 0 and [c.get('name') for c in got] == ['seed 1']
    assert ' ins ' not in out.splitlines()[1] and '1 of 1 runs ok,' in out


def test_a_worse_gyro_metric_regresses_as_the_gyro_ins(both, short_profile, capsys):
    """The gyro entry's horizontal RMS lowered so that the run's is worse by twice what the
    rule allows (absolute + relative x baseline): the gyro case fails, named 'gyro', the
    GF case of the same run does not."""
    tmp, args = both
    f = tmp / 'worse.toml'
    shutil.copy(tmp / 'b.toml', f)
    base = load(f)
    key = (short_profile.name, 1)
    tol = next(t for t in base.tolerances if t.metric == 'rms_horizontal_m')
    new = base.runs_of('gyro')[key]['rms_horizontal_m']
    lowered = (new - 2 * tol.absolute) / (1 + 2 * tol.relative)    # new - b = 2 x allowed(b)
    assert lowered > 0
    save(base.updated({key: {**base.runs_of('gyro')[key], 'rms_horizontal_m': lowered}}, 'gyro'))
    status, got = run_both(both, '--ins', 'gf,gyro', '--baseline', str(f), junit='worse.xml')
    assert status == 1
    gf, gyro = got
    assert gf.get('name') == 'seed 1' and gf.find('failure') is None
    assert gyro.get('name') == 'seed 1 gyro' and 'rms_horizontal_m' in gyro.find('failure').text
    out = capsys.readouterr().out
    assert f'REGRESSED {short_profile.name} seed 1 gyro: rms_horizontal_m' in out
    assert '1 of 2 runs ok (1 gf + 0 gyro), 1 failed' in out


def test_a_gyro_grade_without_the_gyro_ins_is_refused(capsys):
    """--gyro-grade is the gyro INS's: given without it, it would change nothing."""
    assert cli.main(['regress', '--gyro-grade', 'tactical']) == 2
    assert '--gyro-grade tactical: only with the gyro INS' in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(['regress', '--ins', 'gf,compass'])
    assert e.value.code == 2 and 'expected one or more of gf, gyro' in capsys.readouterr().err


@pytest.mark.slow
def test_every_profile_passes_the_repo_baseline(tmp_path):
    junit = tmp_path / 'junit.xml'
    assert cli.main(['regress', '--junit', str(junit)]) == 0
    assert len(cases(ET.parse(junit).getroot())) == len(list_profiles()) * len(DEFAULT_SEEDS)



# -- the paired check ----------------------------------------------------------------------
REPO = load(BASELINE_FILE)
SUITE = sorted(k for k in REPO.runs if k[1] in DEFAULT_SEEDS)     # what `regress` runs
PAIRED = [k for k in SUITE if not REPO.runs[k]['diverged']]        # the runs that pair
DIVERGED = [k for k in SUITE if REPO.runs[k]['diverged']]          # (none since issue 14)


def doc_of(entry, factors=None):
    """A score document holding a baseline entry's metrics, each times factors[metric] (of
    the gyro INS if the entry has a gyro grade)."""
    doc = {'grade': entry['grade'], 'filter': entry['filter']}
    if 'gyro_grade' in entry:
        doc.update(ins='gyro', gyro_grade=entry['gyro_grade'])
    for t in REPO.tolerances:
        *parents, leaf = t.path.split('.')
        node = doc
        for key in parents:
            node = node.setdefault(key, {})
        x = entry[t.metric]
        node[leaf] = x if isinstance(x, bool) else x * (factors or {}).get(t.metric, 1.0)
    return doc


def issue_shift(i):
    """Issue #18's bias walk 140 -> 200 ug/sqrt(s) as it moved the 12 runs that pair: roll
    4-8 %, pitch 5-7 %, velocity 3-4 % worse, spread over the runs (i: the run's index)."""
    u = i / (len(PAIRED) - 1)
    return {'rms_roll_deg': 1.04 + 0.04 * u, 'rms_pitch_deg': 1.07 - 0.02 * u,
            'rms_velocity_mps': 1.03 + 0.01 * (5 * i % 12) / 11}


def outcomes(change=None, keys=SUITE):
    """Outcomes of runs as the repo baseline holds them, a run that pairs changed by
    change(its index in PAIRED) (factors per metric); a run the baseline lacks replays its
    profile's seed 1."""
    out = []
    for key in keys:
        factors = change(PAIRED.index(key)) if change and key in PAIRED else None
        entry = REPO.runs.get(key, REPO.runs[(key[0], 1)])
        out.append(Outcome(*key, doc_of(entry, factors), None, 1.0))
    return out


def pairings(outs):
    return {p.metric: p for p in paired.pair(REPO, judge(REPO, outs))}


@pytest.fixture
def fake_runs(monkeypatch):
    """regress flies nothing: its runs are the repo baseline's own (outcomes), changed by
    fake_runs.change."""
    class Fake:
        change = None
    monkeypatch.setattr(regress_module, 'run_jobs', lambda profiles, seeds, *_: outcomes(
        Fake.change, [(p.name, s) for p in profiles for s in seeds]))
    return Fake


def run_cli(tmp, *args):
    junit = tmp / 'junit.xml'
    status = cli.main(['regress', *args, '--junit', str(junit), '--workers', '1'])
    return status, ET.parse(junit).getroot()


def test_the_issue_shift_fails_the_paired_check_and_no_run(fake_runs, tmp_path, capsys):
    """Issue #18: every run that pairs 3-8 % worse in three metrics, each within its run's
    10 %: no per-run case fails, the paired cases of exactly those metrics do (the 95 %
    interval of the runs, all moved by >= 3 % lies above the 1 % margin), exit status 1."""
    fake_runs.change = issue_shift
    status, root = run_cli(tmp_path)
    assert status == 1
    assert len(cases(root)) == len(SUITE) and all(c.find('failure') is None for c in cases(root))
    failed = {c.get('name') for c in paired_cases(root) if c.find('failure') is not None}
    assert failed == {'rms_roll_deg', 'rms_pitch_deg', 'rms_velocity_mps'}
    out = capsys.readouterr().out
    assert f'{len(SUITE)} of {len(SUITE)} runs ok' in out and 'PAIRED REGRESSED rms_roll_deg' in out
    assert 'paired: 3 of 8 metrics regressed' in out
    # only a run diverged in the baseline is left out, and the runs are the baseline's
    assert ('left out:' in out) == bool(DIVERGED)


def test_an_unchanged_suite_passes_the_paired_check(fake_runs, tmp_path, capsys):
    """Runs are bit-identical: every change is exactly 0, its interval [0, 0], every metric ok."""
    status, root = run_cli(tmp_path)
    assert status == 0
    assert len(paired_cases(root)) == 8      # every metric but the diverged flag
    assert all(c.find('failure') is None and c.find('skipped') is None
               for c in paired_cases(root))
    assert all((p.shift, p.low, p.high, p.verdict) == (0.0, 0.0, 0.0, 'ok')
               for p in pairings(outcomes()).values())
    assert 'paired: 0 of 8 metrics regressed' in capsys.readouterr().out


def test_reordering_the_runs_changes_nothing(fake_runs, tmp_path):
    """The pairing sorts its inputs and sums with fsum: any order of the same runs gives the
    same bits, in the Pairings, the table and the JUnit suite (profiles and seeds named in
    reverse on the command line)."""
    for change in (None, issue_shift):
        outs = outcomes(change)
        first = paired.pair(REPO, judge(REPO, outs))
        for seed in range(5):
            shuffled = random.Random(seed).sample(outs, len(outs))
            again = paired.pair(REPO, judge(REPO, shuffled))
            assert again == first and paired.table(again) == paired.table(first)
    fake_runs.change = issue_shift
    names = [name for name, _, _ in list_profiles()]
    suites = []
    for order in (1, -1):
        status, root = run_cli(tmp_path, *names[::order], '--seed', *map(str, [1, 2, 3][::order]))
        assert status == 1
        suites.append(ET.tostring(root.find("testsuite[@name='gfbench regress paired']")))
    assert suites[0] == suites[1]


def test_each_ins_is_paired_on_its_own(tmp_path, capsys, monkeypatch):
    """Both INSs of every run as the repo baseline holds them, the gyro INS's roll RMS 5 %
    worse on every run (within its run's 10 %): the gyro INS's paired roll check regresses
    (all 15 changes log 1.05, so the interval is that, above the 1 % margin), no other, no
    GF-INS's one; its JUnit case and summary name the INS."""
    def both(profiles, seeds, *_):
        out = []
        for key in [(p.name, s) for p in profiles for s in seeds]:
            gf = doc_of(REPO.runs[key])
            gyro = doc_of(REPO.runs_of('gyro')[key], {'rms_roll_deg': 1.05})
            out.append(Outcome(*key, {**gf, 'by_ins': {'gf': gf, 'gyro': gyro}}, None, 1.0,
                               ('gf', 'gyro')))
        return out
    monkeypatch.setattr(regress_module, 'run_jobs', both)
    status, root = run_cli(tmp_path, '--ins', 'gf,gyro')
    assert status == 1
    assert len(cases(root)) == 2 * len(SUITE) and all(c.find('failure') is None
                                                      for c in cases(root))
    failed = [c.get('name') for c in paired_cases(root) if c.find('failure') is not None]
    assert failed == ['rms_roll_deg gyro'] and len(paired_cases(root)) == 16
    out = capsys.readouterr().out
    assert 'paired: 0 of 8 metrics regressed' in out
    assert 'paired, gyro INS: 1 of 8 metrics regressed over the suite (rms_roll_deg)' in out
    assert 'PAIRED REGRESSED rms_roll_deg gyro: shift +5.00 %' in out


def test_a_single_outlier_run_neither_makes_nor_hides_a_paired_regression():
    """One run's roll RMS x1.6, then x100, the others unchanged: that run regresses on its own,
    the paired roll check does not (the interval's low end is a Walsh average of the 11 others,
    0). And the issue's shift with one run's roll x0.4 (60 % better) is still a paired
    regression: at 95 % the low end is the 14th smallest of 78 Walsh averages, and the
    outlier is in only 12; the t-interval on the mean of the same 12 changes (t quantile
    2.201, 97.5 % of Student t with 11 dof, as tabulated) takes it in and straddles 0."""
    for factor in (1.6, 100.0):
        outs = outcomes(lambda i, f=factor: {'rms_roll_deg': f} if i == 0 else {})
        assert [c.status for c in judge(REPO, outs)].count('regressed') == 1
        assert pairings(outs)['rms_roll_deg'].verdict == 'ok'
    hidden = outcomes(lambda i: {**issue_shift(i), 'rms_roll_deg': 0.4} if i == 0 else
                      issue_shift(i))
    roll = pairings(hidden)['rms_roll_deg']
    assert roll.verdict == 'regressed'
    d = [x for _, _, x in roll.runs]
    mean, sd = sum(d) / len(d), math.sqrt(sum((x - sum(d) / len(d)) ** 2 for x in d) / 11)
    assert mean - 2.201 * sd / math.sqrt(12) < 0 < mean + 2.201 * sd / math.sqrt(12)


def test_a_shift_for_the_better_is_improved_not_a_failure(fake_runs, tmp_path):
    """Pitch 5 % better on every run: improved (whole interval below -1 %), exit status 0;
    NIS moved away from 6 (x0.95: 5.7 -> 5.4) regresses, moved onto 6 improves."""
    fake_runs.change = lambda i: {'rms_pitch_deg': 0.95}
    status, root = run_cli(tmp_path)
    assert status == 0 and pairings(outcomes(fake_runs.change))['rms_pitch_deg'].verdict == \
        'improved'
    assert pairings(outcomes(lambda i: {'nis_mean': 0.95}))['nis_mean'].verdict == 'regressed'
    onto = outcomes(lambda i: {'nis_mean': 6.0 / REPO.runs[PAIRED[i]]['nis_mean']})
    assert pairings(onto)['nis_mean'].verdict == 'improved'


def test_runs_that_cannot_pair_are_left_out_and_named():
    """A failed run, a run not in the baseline, a diverged run (for every metric) and a NaN
    metric (for that metric only) are left out, each with its reason, and the table names
    them; the runs that remain still pair."""
    outs = outcomes(keys=[*SUITE, ('c310-racetrack', 4)])

    def at(profile, seed):
        return outs.index(next(o for o in outs if (o.profile, o.seed) == (profile, seed)))
    outs[at('c310-racetrack', 1)] = Outcome('c310-racetrack', 1, None, 'RuntimeError: boom', 1.0)
    outs[at('c310-racetrack', 2)].doc['rms']['roll_deg'] = None
    outs[at('f16-bank-reversals', 3)].doc['diverged'] = True       # diverged in the new run
    got = pairings(outs)
    assert ('c310-racetrack', 1, 'the run failed') in got['rms_pitch_deg'].left_out
    assert ('c310-racetrack', 4, 'not in the baseline') in got['rms_pitch_deg'].left_out
    assert {k[:2] for k in got['nis_mean'].left_out} >= {*DIVERGED, ('f16-bank-reversals', 3)}
    assert len(got['rms_pitch_deg'].runs) == len(PAIRED) - 2
    assert len(got['rms_roll_deg'].runs) == len(PAIRED) - 3
    text = paired.table(list(got.values()))
    assert 'left out: c310-racetrack seed 1: the run failed' in text
    assert 'left out: c310-racetrack seed 4: not in the baseline' in text
    assert 'left out: f16-bank-reversals seed 3: diverged (new)' in text
    roll = REPO.runs[('c310-racetrack', 2)]['rms_roll_deg']
    assert (f'left out: c310-racetrack seed 2: not a positive finite number ({roll:.4g} -> '
            'NaN) for rms_roll_deg') in text


def test_too_few_runs_give_no_paired_verdict(fake_runs, tmp_path, capsys):
    """One run: fewer than the 6 a 95 % interval needs; the paired cases are skipped, not
    failed, and the table says how to get them (today's one-seed use stays as it was)."""
    fake_runs.change = issue_shift
    status, root = run_cli(tmp_path, 'c310-racetrack', '--seed', '1')
    assert status == 0
    assert all(c.find('skipped') is not None for c in paired_cases(root))
    assert '--seeds N' in capsys.readouterr().out


def test_seeds_gives_a_range_and_excludes_seed(fake_runs, tmp_path, capsys):
    """--seeds N is seeds 1 to N, --seeds A-B is A to B; a seed the baseline does not hold
    fails as missing and is named as left out of the pairing; nonsense is a usage error."""
    def seeds(*args):
        status, root = run_cli(tmp_path, 'c310-racetrack', *args)
        return status, [c.get('name') for c in cases(root)]
    assert seeds('--seeds', '3') == (0, ['seed 1', 'seed 2', 'seed 3'])
    assert seeds('--seeds', '2-3') == (0, ['seed 2', 'seed 3'])
    assert seeds('--seeds', '4')[0] == 1
    out = capsys.readouterr().out
    assert 'MISSING c310-racetrack seed 4' in out
    assert 'left out: c310-racetrack seed 4: not in the baseline' in out
    for bad in (['--seeds', '0'], ['--seeds', '3-2'], ['--seeds', 'x'], ['--seeds', '1-x'],
                ['--seed', '1', '--seeds', '3']):
        with pytest.raises(SystemExit) as e:      # argparse's usage error
            cli.main(['regress', 'c310-racetrack', *bad])
        assert e.value.code == 2
    assert 'not allowed with argument' in capsys.readouterr().err


def test_the_paired_table_is_checked_like_the_rest(tmp_path):
    """[paired] is optional (its defaults: 0.95, 1 %, every flag); a bad value names the
    file, the key and what was expected."""
    rules = ('[tolerance.rms]\npath = "rms.x"\nworse = "higher"\nrelative = 0.1\n'
             'absolute = 0.1\n[tolerance.diverged]\npath = "diverged"\nworse = "true"\n')
    f = tmp_path / 'b.toml'
    f.write_text(rules)
    assert load(f).paired == paired_rule(0.95, 0.01, ('diverged',))
    for table, match in (('confidence = 1.0', r"b\.toml: key 'paired\.confidence' must be a "
                                              r"probability in \[0\.5, 1\)"),
                         ('margin = -0.01', r"key 'paired\.margin' must be a fraction >= 0"),
                         ('exclude_if = ["rms"]', r"key 'paired\.exclude_if\[0\]' must be a "
                                                  r"list of flag metrics"),
                         ('level = 0.9', r"unknown key 'paired\.level'")):
        f.write_text(rules + '[paired]\n' + table + '\n')
        with pytest.raises(BaselineError, match=match):
            load(f)


def paired_rule(*args):
    return type(REPO.paired)(*args)


def test_updating_the_baseline_keeps_its_comments(tmp_path):
    """--update-baseline rewrites the runs; the text above them, the tolerances' and the
    margins' reasons, stays as written (as long as it still reads as the same rules)."""
    f = tmp_path / 'baseline.toml'
    shutil.copy(BASELINE_FILE, f)
    text = f.read_text()
    head = text[:text.index('\n[runs.') + 1]
    base = load(f)
    key = PAIRED[0]
    save(base.updated({key: {**base.runs[key], 'rms_roll_deg': 9.0}}))
    assert f.read_text().startswith(head) and load(f).runs[key]['rms_roll_deg'] == 9.0
    assert {k: e for k, e in load(f).runs.items() if k != key} == \
        {k: e for k, e in REPO.runs.items() if k != key}
    # rules changed since: that part is written anew, from the rules
    save(replace(base, paired=paired_rule(0.95, 0.02, ('diverged',))))
    assert not f.read_text().startswith(head) and load(f).paired.margin == 0.02


WALK = 30 * 1e-6 * 9.80665   # m/s^2/sqrt(s)


@pytest.mark.slow
def test_a_real_process_noise_change_fails_only_the_paired_check(tmp_path, monkeypatch,
                                                                 capsys):
    """Issue #18 flown: c310-racetrack seeds 1-6 (6: the fewest a 95 % interval takes; this
    profile reacts as the issue says, the f16 hardly does) recorded as a baseline on this
    tree, then flown again with a lumped-bias walk of 30 ug/sqrt(s) in the filter's model
    that the datasheet has not (the kind of walk issue 14 removed; as the instability's
    driving noise in the config nav.config loads): no run regresses, the paired roll,
    pitch and velocity checks do. 15-30 s: one truth, 12 runs in this process."""
    base = tmp_path / 'baseline.toml'
    shutil.copy(BASELINE_FILE, base)            # the repo's tolerances and [paired]
    args = ['c310-racetrack', '--seeds', '6', '--baseline', str(base)]
    assert run_cli(tmp_path, *args, '--update-baseline')[0] == 0
    load_config = pipeline.load_config

    def noisier(*a, **kw):
        cfg = load_config(*a, **kw)
        s = cfg.sensor          # a walk of WALK: its instability's driving noise 2 sigma^2 / tau
        sigma = WALK * math.sqrt(s.bias_correlation_s / 2)
        return replace(cfg, sensor=replace(s, bias_instability_mps2=sigma))
    monkeypatch.setattr(pipeline, 'load_config', noisier)
    status, root = run_cli(tmp_path, *args)
    assert status == 1
    assert all(c.find('failure') is None for c in cases(root))
    failed = {c.get('name') for c in paired_cases(root) if c.find('failure') is not None}
    assert {'rms_roll_deg', 'rms_pitch_deg', 'rms_velocity_mps'} <= failed
    assert '6 of 6 runs ok' in capsys.readouterr().out
