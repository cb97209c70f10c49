// A very small test framework: TEST(name) { CHECK(cond); }, run by main() in the test file.
#ifndef KOBOT_CHECK_H
#define KOBOT_CHECK_H

#include <stdio.h>

#include <vector>

// A test is a plain function, held by its address: binding the function itself to a reference
// (as std::function's constructor does) is what GCC's UndefinedBehaviorSanitizer rejects on ARM
// Thumb code, whose function addresses are odd (the Thumb bit), as "reference binding to
// misaligned address".
typedef void (*TestBody)();

struct TestCase {
    const char* name;
    TestBody body;
};

inline std::vector<TestCase>& test_registry() {
    static std::vector<TestCase> tests;
    return tests;
}

inline int& check_failures() {
    static int failures = 0;
    return failures;
}

struct TestRegistrar {
    TestRegistrar(const char* name, TestBody body) { test_registry().push_back({name, body}); }
};

#define TEST(name)                                          \
    static void test_##name();                              \
    static TestRegistrar registrar_##name(#name, &test_##name); \
    static void test_##name()

#define CHECK(cond)                                                               \
    do {                                                                          \
        if (!(cond)) {                                                            \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
            check_failures()++;                                                   \
        }                                                                         \
    } while (0)

#define CHECK_EQ(a, b)                                                                        \
    do {                                                                                      \
        long long va_ = static_cast<long long>(a), vb_ = static_cast<long long>(b);           \
        if (va_ != vb_) {                                                                     \
            fprintf(stderr, "%s:%d: CHECK_EQ failed: %s == %s (%lld != %lld)\n", __FILE__, __LINE__, #a, #b, \
                    va_, vb_);                                                                \
            check_failures()++;                                                               \
        }                                                                                     \
    } while (0)

inline int run_all_tests() {
    int failed_tests = 0;
    for (const TestCase& t : test_registry()) {
        int before = check_failures();
        t.body();
        bool ok = check_failures() == before;
        if (!ok) failed_tests++;
        printf("%s %s\n", ok ? "ok  " : "FAIL", t.name);
    }
    printf("%zu tests, %d failed\n", test_registry().size(), failed_tests);
    return failed_tests ? 1 : 0;
}

#endif
