/* The master's inner loop in C (cosim/cloop/README.md): K communication steps of a run whose
 * every block has a C step, as a flat program of copies and calls compiled from the schedule.
 *
 * This file knows nothing of what the blocks are. A block gives the loop C functions
 * (cl_fn: an FMU's FMI calls, fmus/common/fmi_step.c; a law's twin, controllers/kernels/law.c)
 * and the addresses of its buffers; the loop copies signals between those buffers and the bus
 * (every output and constant of the run, one array), records rows and checks the divergence
 * bound, in the order the Python loop (cosim/master/loop.py) does, so that a run gives the same
 * numbers either way, bit for bit. It returns to Python before any step that needs Python (a
 * full chunk of rows, a checkpoint, the last step, a progress report) and at any call that
 * fails, with the step and the op, so that Python reports or retakes it as it would have.
 * Compiled without contraction (-ffp-contract=off): f * x + o rounds as numpy's does. */
#include <math.h>
#include <string.h>

typedef int (*cl_fn)(void *self, double t, double H);

enum { CL_COPY = 0, CL_AXPB = 1, CL_CALL = 2, CL_ROW = 3 };

/* One op of the program. */
typedef struct {
    int kind, n;             /* CL_*; the values copied */
    double *dst;             /* COPY, AXPB, ROW */
    const double *src;       /* COPY, AXPB */
    double f, o;             /* AXPB: dst = f src + o; CALL: f is the block's step H */
    cl_fn fn;                /* CALL: fn(self, t, H), non-zero: failed */
    void *self;
    const double *const *table;   /* ROW: dst = the row *row of the table *table (n wide); ++*row */
    long *row;
} cl_op;

/* What the master hands over, and what the loop hands back. */
typedef struct cl_loop_s {
    const cl_op *ops;
    const long *start;       /* 3 P + 1 offsets into ops: phase j's io from start[3j], its
                              * advance from start[3j + 1], its refresh from start[3j + 2] */
    long P;
    double t0, h;
    long n_steps;
    const double *bus;
    /* recording: a row is bus[rec_idx[0 .. rec_w)] at times rec_t */
    const long *rec_idx;
    long rec_w, rec_stride;
    double *rec_t, *rec_data;
    long rows, rows_stop;    /* rows in the buffer; the loop stops before a step that reaches rows_stop */
    long next_rec, record_every;   /* record_every 0: nothing is recorded */
    /* the divergence bound: |bus[chk_idx[i]]| < chk_lim[i] at every check_every-th step */
    const long *chk_idx;
    const double *chk_lim;
    long n_chk, next_check, check_every;
    /* out */
    long k;                  /* the step the loop stopped at */
    long op;                 /* the failing op (index into ops) */
    int rc;                  /* its return code */
    /* in: >= 0 to take the first step from this op on (its block handled a failed call in
     * Python, before it), in its io or advance; the loop sets it back to -1 */
    long resume;
} cl_loop;

enum { CL_DONE = 0, CL_PYTHON = 1, CL_FAILED = 2, CL_BEYOND = 3 };

static int exec_ops(const cl_op *op, const cl_op *end, double t, cl_loop *L)
{
    const cl_op *ops = L->ops;
    for (; op < end; op++) {
        switch (op->kind) {
        case CL_COPY:
            if (op->n == 1) *op->dst = *op->src;
            else memcpy(op->dst, op->src, (size_t)op->n * sizeof(double));
            break;
        case CL_AXPB:
            for (int i = 0; i < op->n; i++) op->dst[i] = op->f * op->src[i] + op->o;
            break;
        case CL_CALL: {
            L->op = op - ops;   /* read by cosim.guard if the call crashes */
            const int rc = op->fn(op->self, t, op->f);
            if (rc) {
                L->rc = rc;
                return 1;
            }
            break;
        }
        case CL_ROW:
            memcpy(op->dst, *op->table + (size_t)op->n * (size_t)(*op->row)++, (size_t)op->n * sizeof(double));
            break;
        }
    }
    return 0;
}

/* Steps k_from .. k_end - 1 (k_end <= n_steps: the last step is Python's), each as the Python loop
 * takes it: the io of its phase's blocks, its row, the check, their advance, the refresh of the
 * blocks whose step ends at k + 1. Returns CL_DONE at k_end, CL_PYTHON before the io of a step
 * whose row fills the chunk (Python takes that step), CL_FAILED after a call failed (L->op,
 * L->rc; L->k is the step, k + 1 for a refresh), CL_BEYOND when a value is beyond its bound
 * after the io and row of step L->k. */
int cl_run(cl_loop *L, long k_from, long k_end)
{
    const cl_op *ops = L->ops;
    const long *start = L->start, P = L->P;
    const double t0 = L->t0, h = L->h;
    const double *bus = L->bus;
    long next_rec = L->next_rec, next_check = L->next_check, rows = L->rows;
    const long every = L->record_every, n_steps = L->n_steps;
    int status = CL_DONE;
    long k = k_from, resume = L->resume;
    L->resume = -1;
    for (; k < k_end; k++) {
        const double t = t0 + (double)k * h;
        const long j = P > 1 ? k % P : 0;
        const cl_op *io = ops + start[3 * j], *adv = ops + start[3 * j + 1];
        int rec = every && k >= next_rec, check = k >= next_check;
        L->k = k;               /* as L->op */
        if (resume >= 0) {      /* the rest of a step whose block handled its failed call */
            if (resume < start[3 * j + 1]) io = ops + resume;
            else { io = adv; adv = ops + resume; rec = check = 0; }
            resume = -1;
        } else if (rec && rows + 1 >= L->rows_stop) { status = CL_PYTHON; break; }
        if (exec_ops(io, ops + start[3 * j + 1], t, L)) { status = CL_FAILED; break; }
        if (rec) {
            const long nr = k + every - k % every;
            next_rec = nr < n_steps ? nr : n_steps;
            double *row = L->rec_data + rows * L->rec_stride;
            for (long i = 0; i < L->rec_w; i++) row[i] = bus[L->rec_idx[i]];
            L->rec_t[rows++] = t;
            L->rows = rows;     /* as L->op: the rows a crash report flushes */
        }
        if (check) {
            const long nc = k + L->check_every;
            next_check = nc < n_steps ? nc : n_steps;
            long i = 0;
            for (; i < L->n_chk; i++)
                if (!(fabs(bus[L->chk_idx[i]]) < L->chk_lim[i])) break;
            if (i < L->n_chk) { status = CL_BEYOND; break; }
        }
        if (exec_ops(adv, ops + start[3 * j + 2], t, L)) { status = CL_FAILED; break; }
        const double t1 = t0 + (double)(k + 1) * h;
        if (exec_ops(ops + start[3 * j + 2], ops + start[3 * j + 3], t1, L)) {
            status = CL_FAILED;
            k++;
            break;
        }
    }
    L->k = k;
    L->next_rec = next_rec;
    L->next_check = next_check;
    L->rows = rows;
    return status;
}
