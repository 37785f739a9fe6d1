"""The CPU split and the critical path of gfbench.perf.budget."""
import time

from gfbench.perf import budget


def _spin(n=200_000):
    return sum(i * i for i in range(n))


def test_a_budget_off_records_nothing(tmp_path):
    b = budget.Budget(None)
    with b.section('work'):
        _spin()
    b.waited('input', 1.0)
    b.write('nav')
    assert not b.sections and not b.waits and not list(tmp_path.iterdir())


def test_sections_split_the_main_threads_cpu_and_waits_add_up(tmp_path):
    b = budget.Budget(tmp_path)
    with b.section('work'):
        _spin()
    with b.section('work'):
        _spin()
    b.waited('input', 0.25)
    b.waited('input', 0.5)
    b.write('nav', start_cpu_s=0.125)
    doc = budget.read_all(tmp_path)['nav']
    # CPU clocks only move forward: the section's CPU is positive (a loop of 4e5 steps takes
    # milliseconds), and the sections with the rest make up no more than the process's CPU
    assert doc['sections_s']['work'] > 0
    assert sum(doc['sections_s'].values()) <= doc['cpu_s'] + 1e-9
    assert doc['waits_s'] == {'input': 0.75}
    assert doc['start_cpu_s'] == 0.125
    assert doc['wall_s'] >= 0 and doc['other_threads_s'] >= 0


def test_a_section_counts_cpu_not_sleep(tmp_path):
    b = budget.Budget(tmp_path)
    with b.section('sleep'):
        time.sleep(0.05)
    # a sleeping thread uses (next to) no CPU: far below the 50 ms it slept, even on a
    # loaded machine, where only wall time stretches
    assert b.sections['sleep'] < 0.025


def _doc(role, wall, **waits):
    return {'role': role, 'wall_s': wall, 'waits_s': waits}


def test_the_critical_path_is_the_process_that_waits_least_on_the_others():
    # the bench waits for credits half its run, the nav for input a tenth, the recorder for
    # input a third: the nav holds the others up; fly itself only waits on its children
    docs = {'bench': _doc('bench', 10, credits=5), 'nav': _doc('nav', 10, input=1),
            'record': _doc('record', 9, input=3), budget.FLY: _doc(budget.FLY, 11)}
    role, idle = budget.critical_path(docs)
    assert role == 'nav'
    assert idle == {'bench': 0.5, 'nav': 0.1, 'record': 3 / 9}
