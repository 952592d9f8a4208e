//! libtorch's intra-op thread count, set for a scope and put back when the scope ends,
//! on every return path (a `?` included).

/// Sets libtorch's intra-op threads to `n` until dropped, then restores the count found.
/// Small batched forwards run best on one thread: with more, the OpenMP workers
/// spin-wait after each op on cores that other work (the MuJoCo worlds) needs.
#[must_use = "the count is put back when this guard is dropped"]
pub struct IntraOpThreads {
    before: i32,
}

impl IntraOpThreads {
    pub fn set(n: i32) -> IntraOpThreads {
        let before = tch::get_num_threads();
        let n = n.max(1);
        if before != n {
            tch::set_num_threads(n);
        }
        IntraOpThreads { before }
    }
}

impl Drop for IntraOpThreads {
    fn drop(&mut self) {
        if tch::get_num_threads() != self.before {
            tch::set_num_threads(self.before);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::IntraOpThreads;

    fn fails_inside(n: i32) -> Result<(), String> {
        let _threads = IntraOpThreads::set(n);
        assert_eq!(tch::get_num_threads(), n);
        Err("an early return".into())
    }

    #[test]
    fn the_count_is_set_inside_and_put_back_after_an_early_return() {
        tch::set_num_threads(2);
        assert!(fails_inside(1).is_err());
        assert_eq!(tch::get_num_threads(), 2, "restored after the `?`-style return");
        {
            let _outer = IntraOpThreads::set(1);
            {
                let _inner = IntraOpThreads::set(2);
                assert_eq!(tch::get_num_threads(), 2);
            }
            assert_eq!(tch::get_num_threads(), 1, "nested guards unwind in order");
        }
        assert_eq!(tch::get_num_threads(), 2);
    }
}
