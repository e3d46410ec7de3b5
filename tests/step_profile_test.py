"""benchmarks/step_profile.py: attributing XLA ops to the parts of a step."""

from bench_util import load_benchmark
import pytest

FWD = 'jit(train_step)/jvp(Model)/Model._encode/grid/while/body'
BWD = 'jit(train_step)/transpose(jvp(Model))'


def _line(instr, source=None):
  meta = f', metadata={{op_name="{source}"}}' if source else ''
  return f'  {instr}{meta}'


HLO = '\n'.join(
  [
    'ENTRY %main {',
    _line('%gather.1 = f32[4,2] gather(%t, %i)', f'{FWD}/gather'),
    _line('%dot.66 = f32[4,2] dot(%w, %gather.1), lhs_batch_dims={0}'),
    _line('%fusion.2 = f32[4,2] fusion(%dot.66)', f'{FWD}/dynamic_slice'),
    _line(
      '%scatter.3 = f32[9,2] scatter(%z, %i, %g)',
      f'{BWD}/Model._encode/grid/while/body/scatter-add',
    ),
    _line('%dot.7 = f32[4,64] dot(%x, %k)', f'{BWD}/mlp/trunk_1/transpose'),
    _line('ROOT %add.9 = f32[9,2] add(%p, %u)', 'jit(train_step)/adam/add'),
    '}',
  ]
)


@pytest.fixture(scope='module')
def step_profile():
  return load_benchmark('step_profile')


def test_ops_are_attributed_to_parts(step_profile):
  sources = step_profile.op_sources(HLO)
  # An op without metadata takes its user's source.
  assert 'grid' in sources['dot.66'].split('/')
  part = step_profile.part_of
  assert part('gather.1', sources['gather.1']) == 'grid: gathers'
  assert part('scatter.3', sources['scatter.3']).startswith('grid: table')
  assert part('dot.66', sources['dot.66']).startswith('grid: corners')
  assert part('dot.7', sources['dot.7']) == 'MLPs'
  assert part('add.9', sources['add.9']).startswith('optimiser')
  assert (
    part('x', 'jit(f)/jvp(Model)/Model._sample/sort')
    == 'sampling and resampling'
  )
  assert part('x', 'jit(f)/interlevel_loss/add').startswith('proposal')
  assert step_profile.is_backward(sources['scatter.3'])
  assert not step_profile.is_backward(sources['gather.1'])
