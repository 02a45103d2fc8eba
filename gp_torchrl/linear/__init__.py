"""Linear GP: register-machine programs (Brameier & Banzhaf) as policies, after Videau et al. 2022.

A *program* is a list of instructions ``Instruction(op, dest, a, b)`` run in order on a register
file of floats (Videau's layout, ``GPRL/genetic_programming/linearGP.py``)::

    r = [calc 0 .. n_calc-1 | inputs x0 .. x{n-1} | constants c0 .. c{m-1}]

* calculation registers start at 0.0 and are the only ones written; the first ``n_outputs`` of
  them are the outputs (``r[0] .. r[A-1]``);
* input registers hold the raw observation, constant registers the program's constants
  (``spec.constants``); both are read-only.

Instructions (``op``: name, complexity, what ``r[dest]`` gets; ``a``/``b`` are register indices):

========  ====  =====================================================================
add       1     ``r[a] + r[b]``  (``sub``, ``mul``: ``-``, ``*``, also 1)
pow       2     ``|r[a]| ** r[b]`` if ``|r[b]| <= 10`` and ``1e-3 < |r[a]| < 1e3``, else 1.0
div       2     ``r[a] / r[b]`` if ``|r[b]| > 1e-6``, else 1.0            (docs/design.md)
mod       4     ``fmod(r[a], r[b])`` (C ``fmod``, sign of ``r[a]``) if ``|r[b]| > 1e-3``, else 0.0
sin       4     ``sin(r[a])``                                                (1 operand)
exp       4     ``exp(min(r[a], 20))``                                       (1 operand, DESIGN)
log       3     ``log(|r[a]|)`` if ``|r[a]| > 1e-6``, else 0.0               (1 operand, DESIGN)
ifneg     4     ``-r[a]`` if ``r[a] > r[b]``, else ``r[a]``   (Videau's "if neg")
gt, lt    4     ``r[a] > r[b]`` / ``r[a] < r[b]`` as 0.0 / 1.0 (not in Videau's sets)
if_gt     4     branch: run the next instruction only where ``r[a] > r[b]``  (no ``dest``)
if_lt     4     branch: run the next instruction only where ``r[a] < r[b]``  (no ``dest``)
========  ====  =====================================================================

Encoding: every instruction has all four fields and all of them are valid register indices
(``dest`` a calculation register, ``a``/``b`` any register); one-operand ops ignore ``b`` (kept,
as in Videau's code, for a later change of op) and branches ignore ``dest`` (0 when drawn;
Videau's 255 is no register).
Every result written to a register is clipped to ``[-REGISTER_LIMIT, REGISTER_LIMIT]``.
Consecutive branches are a conjunction (nested ifs); a branch with no instruction after it does
nothing. Branches make the program a per-row computation: each observation row follows its own
path, there is no data-dependent control flow across rows.

Actions: argmax over the ``A`` output registers (ties: lowest index). With ``spec.threshold``
every output is read as ``r[i] > 0`` and given as 0.0 / 1.0, so a one-register two-action spec
works with ``gp_torchrl.rl.actors.ArgmaxAction`` (action 1 where the output is non-zero).
A continuous spec (``make_spec(..., continuous=True)``, a Box action space) has one raw output
register per action dimension (never thresholded); the actor clips them to the bounds
(``gp_torchrl.rl.actors.ClipAction``) and the program's JSON records ``"continuous": true``.

Complexity: sum of the op complexities over the *effective* instructions (introns removed by
the standard backward liveness analysis, Brameier & Banzhaf Algorithm 3.1).

Evaluation: :class:`ProgramBatch` runs a whole population as one torch module, one step per
instruction position (of the intron-free programs), a few vectorised torch calls per step;
:func:`reference_outputs` is an independent instruction-by-instruction numpy interpreter.

What comes from Videau's code (``GPRL/genetic_programming/linearGP.py``, ``experiments/linGP.py``
and ``conf/conf_lingp_1234.yml`` of the public copy MadhuriMapari/AIML-589-Project):

* the register layout and initial values (calculation registers 0.0, constants 1.0 .. 10.0 from
  ``np.arange(1, nb + 1)``), ``n_calc = 4`` and 10 constants, initial lengths 2 .. 5;
* the instruction set, the op sets (``"small"``: + - * / and the two branches; ``"extended"``:
  + sin exp log; ``"all"``: Videau's 12 ops), the op complexities (``opcode_complexity``);
* ``randomInstruction``: with probability ``p_const`` = 0.3 one operand is a constant register
  (never both), with probability ``p_branch`` = 0.3 a branch; the last instruction of a random
  program is never a branch; ``to_effective`` (a guarded instruction keeps its ``dest`` live);
* ``mutate``: deletion (0.6), insertion (0.3), swap (0.1) and modification (0.5), each tried
  independently in that order, as in ``linGP.mutate`` (and thesis section 5.2); deletion of a
  random instruction, insertion at a random place with ``dest`` drawn from the registers live
  there, swap of effective instructions, and ``mutInstr``'s modification of an effective
  instruction: register (0.3), op (0.3) or constant (0.4, N(0, 1) added to a constant read by
  an effective instruction; constants are per program, so they live in each program's spec);
* outputs: ``action_space.n`` output registers and argmax, also for two actions (Videau's
  one-register ``> 0`` rule is never reached for discrete Gym spaces); ``make_spec`` offers the
  thresholded single register as an option.

What was changed: div, log and exp follow docs/design.md (Videau: ``|b| > 1e-3``, ``|a| > 1e-5``,
``|a| < 32``, and 1e7 when undefined); pow's undefined value is 1.0 as div's (Videau: 1e7);
results are clipped at a fixed 1e15 (Videau: ``sqrt`` of the dtype's largest float), so float32
and float64 agree and float32 never overflows to inf; consecutive branches are AND-ed (Videau's
``np.logical_and(tmp, mask)`` discards its result, so only the first condition counts) and a
branch masks rows (Videau's batched ``execute`` skips the next instruction for every row unless
all rows pass; its policies run one observation at a time, where both agree); ``gt``/``lt`` as
0/1 registers are an addition (docs/design.md's comparisons), outside the named sets; only Python's
``random`` is used (Videau also draws from ``np.random``); a modified or inserted instruction
gets its ``dest`` from the registers live right *after* it, the ones that make it effective
(Videau: before it); a modified register operand is a constant with probability ``p_const``
(Videau's ``mutInstr`` uses its constant-mutation weight 0.4 there, a name clash); the length
is bounded by ``spec.max_length`` (Videau: unbounded).
``mutate(..., exclusive=True)`` applies exactly one of the four operators instead.

Where each concern lives: :mod:`~gp_torchrl.linear.program` (instructions, registers, effective
code), :mod:`~gp_torchrl.linear.mutation` (random programs, mutation, the constant search's
edits), :mod:`~gp_torchrl.linear.reference` (the numpy reference interpreter),
:mod:`~gp_torchrl.linear.batch` (the torch :class:`ProgramBatch` and its C++ twin),
:mod:`~gp_torchrl.linear.export` (listing, sympy, JSON), :mod:`~gp_torchrl.linear.genome`
(:class:`ProgramGenome`, the programs behind :class:`gp_torchrl.genome.Genome`). The algorithm,
:class:`~gp_torchrl.algorithms.lineargp.LinearGP`, lives with the others in
:mod:`gp_torchrl.algorithms.lineargp`.
"""

from gp_torchrl.linear.batch import NATIVE_LGP_OPS, ProgramBatch
from gp_torchrl.linear.export import (
    MAX_FORMULA_NODES,
    ProgramParseError,
    formula_size,
    formula_strings,
    program_body,
    program_from_dict,
    program_to_dict,
    to_listing,
    to_sympy,
)
from gp_torchrl.linear.genome import ProgramGenome
from gp_torchrl.linear.mutation import (
    delete_effective,
    init_population,
    insert_input_term,
    make_toolbox,
    mutate,
    perturb_constants,
    random_instruction,
    random_program,
)
from gp_torchrl.linear.program import (
    MAX_PROGRAM_LENGTH,
    MAX_REGISTERS,
    OP_SETS,
    OPS,
    REGISTER_LIMIT,
    VIDEAU_CONSTANTS,
    Instruction,
    LinearGPSpec,
    OpSpec,
    Program,
    check_program,
    complexity,
    effective_instructions,
    make_spec,
    remove_introns,
)
from gp_torchrl.linear.reference import reference_outputs

__all__ = [
    "MAX_FORMULA_NODES",
    "MAX_PROGRAM_LENGTH",
    "MAX_REGISTERS",
    "NATIVE_LGP_OPS",
    "OPS",
    "OP_SETS",
    "REGISTER_LIMIT",
    "VIDEAU_CONSTANTS",
    "Instruction",
    "LinearGPSpec",
    "OpSpec",
    "Program",
    "ProgramBatch",
    "ProgramGenome",
    "ProgramParseError",
    "check_program",
    "complexity",
    "delete_effective",
    "effective_instructions",
    "formula_size",
    "formula_strings",
    "init_population",
    "insert_input_term",
    "make_spec",
    "make_toolbox",
    "mutate",
    "perturb_constants",
    "program_body",
    "program_from_dict",
    "program_to_dict",
    "random_instruction",
    "random_program",
    "reference_outputs",
    "remove_introns",
    "to_listing",
    "to_sympy",
]
