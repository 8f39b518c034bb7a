//! The CPU backend: each job on one rayon task, through the engine's own evaluator (and
//! eigenvalue solver).

use disperse_engine::analysis::LoopMatrix;
use disperse_engine::fastresp::ResponseScratch;
use faer::{c64, Mat};
use rayon::prelude::*;

use crate::{Backend, BackendError, ResponseJob, ScanJob};

/// L(jω) by [`disperse_engine::fastresp::BlockResponse::eval_into`], jobs in parallel on
/// the current rayon pool: −K·P from the two responses, exactly what
/// [`disperse_engine::analysis::CaseModel::loop_matrix`] computes where a delay separates
/// plant and controller (for a delay-free loop it takes their series connection instead,
/// equal to rounding). The loci scan by [`ScanDf::exact_flags`](disperse_engine::describing::ScanDf::exact_flags).
#[derive(Debug, Default, Clone, Copy)]
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn loop_responses(
        &self,
        jobs: &[ResponseJob<'_>],
    ) -> Result<Vec<Vec<LoopMatrix>>, BackendError> {
        Ok(jobs.par_iter().map(cpu_job).collect())
    }
    fn scan_flags(&self, jobs: &[ScanJob<'_>]) -> Result<Vec<Vec<u8>>, BackendError> {
        Ok(jobs.par_iter().map(|j| j.scan.exact_flags(j.l)).collect())
    }
    fn eigenvalues(
        &self,
        matrices: &[faer::MatRef<'_, f64>],
    ) -> Result<Vec<Option<Vec<c64>>>, BackendError> {
        Ok(matrices
            .par_iter()
            .map(|a| disperse_engine::linalg::eigenvalues(*a).ok())
            .collect())
    }
    fn name(&self) -> &'static str {
        "cpu"
    }
    fn device(&self) -> String {
        format!("{} threads", rayon::current_num_threads())
    }
}

fn cpu_job(job: &ResponseJob<'_>) -> Vec<LoopMatrix> {
    let mut sp = ResponseScratch::default();
    let mut sk = ResponseScratch::default();
    let (mut p, mut k) = (Mat::<c64>::zeros(0, 0), Mat::<c64>::zeros(0, 0));
    let mut kp = Mat::<c64>::zeros(7, 7);
    job.grid
        .iter()
        .map(|&w| {
            job.plant.eval_into(w, &mut p, &mut sp);
            job.controller.eval_into(w, &mut k, &mut sk);
            faer::linalg::matmul::matmul(
                kp.as_mut(),
                faer::Accum::Replace,
                k.as_ref(),
                p.as_ref(),
                c64::new(1.0, 0.0),
                faer::Par::Seq,
            );
            let mut l = [[c64::new(0.0, 0.0); 7]; 7];
            for (i, row) in l.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = -kp[(i, j)];
                }
            }
            l
        })
        .collect()
}
